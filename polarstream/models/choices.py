"""What the command line offers about networks, without importing torch: context modes, preset
names and their ``--help`` lines, sweeps per cloud, precisions and the shipped weights' path."""

import enum
import os


class ContextMode(str, enum.Enum):
    """Azimuth padding of every backbone 3x3 conv of a sector (DESIGN.md §3)."""

    NONE = "none"                    # zero padding
    TRAILING = "trailing"            # CPx1: preceding sector of the current sweep
    BIDIRECTIONAL = "bidirectional"  # CPx2: CPx1 + following sector of the previous sweep


# The networks of ``polarstream.models.registry.NETWORKS`` by name, each with a line for --help.
PRESET_SUMMARIES = {
    "paper": "PolarStream (the paper's network)",
    "small": "a narrow PolarStream on a coarse grid",
    "narrow": "a narrow PolarStream on the paper's grid (trains on a CPU)",
    "cartesian": "the paper's baseline on Cartesian pillars, sectors alone",
    "han": "Han et al.: Cartesian pillars, an LSTM across the sectors of a sweep",
    "strobe": "STROBE: Cartesian pillars, a memory of the previous sweep",
    "small-cartesian": "a narrow cartesian",
    "small-han": "a narrow han",
    "small-strobe": "a narrow strobe",
}

# Sweeps per cloud a network reads by default: PolarStream's 10; STROBE reads one sweep per
# cloud (its memory aggregates the past, paper §5.3).
DEFAULT_NSWEEPS, SWEEP_MEMORY_NSWEEPS = 10, 1

# The inference form's precisions (``polarstream.models.inference.PRECISIONS`` maps them to dtypes).
PRECISION_NAMES = ("fp64", "fp32", "bf16", "fp16")

# Where the trained weights ship inside the package (installed with it): the paper network.
WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights")
SHIPPED_WEIGHTS = os.path.join(WEIGHTS_DIR, "polarstream_paper_n4.pt")
