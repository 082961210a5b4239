"""scripts/gpu_check.sh, the GPU record of the tree: its dry run names existing tests and
benchmark scripts, and it refuses unknown choices."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "gpu_check.sh")


def dry_run(tmp_path, **env):
    environment = dict(os.environ, DRY_RUN="1", OUT=str(tmp_path / "out"), PYTHON=sys.executable,
                       TRAIN_DATA=str(tmp_path / "data"), **env)
    return subprocess.run(["bash", SCRIPT], env=environment, capture_output=True, text=True,
                          timeout=120)


def test_the_dry_run_names_existing_tests_and_benchmarks(tmp_path):
    result = dry_run(tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    scripts = re.findall(r" ((?:\.\./\w+/)?\w+\.py) ", result.stdout)
    assert "setup.py" in scripts  # the build, in the repository root
    scripts.remove("setup.py")
    for script in scripts:  # run in benchmarks/
        assert os.path.isfile(os.path.join(ROOT, "benchmarks", script)), script
    for name in ("bench_scatter.py", "bench_context_pad.py", "bench_range_norm.py",
                 "bench_nms.py", "bench_canvas_memory.py", "bench_model.py",
                 "bench_sector_step.py", "profile_sector_step.py", "profile_train_step.py",
                 "bench_sector_host.py", "bench_cpp_stream.py", "bench_band_conv.py",
                 "bench_readout.py", "results_markdown.py",
                 "../experiments/precision_parity.py"):
        assert name in scripts
    pads = [line for line in lines if "bench_context_pad.py" in line]
    assert len(pads) == 2 and pads[1].endswith("--channels-last")
    configure = next(line for line in lines if line.startswith("cmake -S . -B build/cmake-cuda"))
    assert "-DPOLARSTREAM_WITH_CUDA=ON" in configure and "-DCMAKE_CUDA_ARCHITECTURES=90" in configure
    shipped = "--checkpoint ../polarstream/weights/polarstream_paper_n4.pt"
    assert os.path.isfile(os.path.join(ROOT, "polarstream", "weights", "polarstream_paper_n4.pt"))
    for script in ("bench_sector_step.py", "profile_sector_step.py", "precision_parity.py"):
        runs = [line for line in lines if re.search(rf"(^|[ /]){script} ", line)]
        assert runs and all(shipped in line for line in runs)
    program = "../build/cmake-cuda/polarstream_stream_sectors"
    assert all(program in line for line in lines if "bench_cpp_stream.py" in line)
    pytest_line = next(line for line in lines if " -m pytest " in line and "--tool" not in line)
    files = [w for w in pytest_line.split() if w.startswith("tests/")]
    assert "tests/ops/test_cuda_parity.py" in files and all(
        os.path.isfile(os.path.join(ROOT, f)) for f in files)
    phases = (tmp_path / "out" / "phases.txt").read_text().splitlines()
    assert phases[0].endswith("start") and phases[-1].endswith("done")


def test_empty_choices_run_nothing_but_the_build(tmp_path):
    result = dry_run(tmp_path, TESTS="none", SANITIZERS="", BENCHMARKS="")
    assert result.returncode == 0, result.stderr
    commands = [line for line in result.stdout.splitlines() if ".py" in line]
    assert [c for c in commands if "setup.py" not in c and "results_markdown.py" not in c] == []


def test_unknown_choices_are_refused(tmp_path):
    result = dry_run(tmp_path, TESTS="some")
    assert result.returncode == 2 and "TESTS must be gpu, all or none" in result.stderr
    result = dry_run(tmp_path, TESTS="none", SANITIZERS="", BENCHMARKS="scatter speed")
    assert result.returncode == 2 and "unknown benchmark 'speed'" in result.stderr


def test_the_sanitizers_run_over_the_cuda_op_tests_with_a_control(tmp_path):
    tools = tmp_path / "bin"
    tools.mkdir()
    (tools / "compute-sanitizer").write_text("#!/bin/sh\n")
    (tools / "compute-sanitizer").chmod(0o755)
    result = dry_run(tmp_path, TESTS="none", BENCHMARKS="scatter", SANITIZER_TIMEOUT="77",
                     PATH=f"{tools}{os.pathsep}{os.environ['PATH']}")
    assert result.returncode == 0, result.stderr
    runs = [line for line in result.stdout.splitlines() if "--tool" in line]
    assert sorted(line.split("--tool ")[1].split()[0] for line in runs) == [
        "initcheck", "initcheck", "memcheck", "racecheck"]
    for line in runs:
        if " -m pytest " in line:
            assert "timeout -s INT -k 60 77 " in line
            assert line.endswith("tests/ops/test_kernel_coverage.py -k cuda and not compile and "
                                 "not opcheck and not graph and not gradcheck")
        else:
            assert "torch.aminmax" in line
