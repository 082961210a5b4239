// Streams lidar sweeps sector by sector through a PolarStream sector package
// (`polarstream export --format aoti`), keeping in C++ what the Python StreamingRuntime keeps:
// the context padding state, the stateful NMS of the sweep and the per-point labels.
//
//   polarstream_stream_sectors PACKAGE.pt2 CLOUDS_DIR OUT_DIR
//
// CLOUDS_DIR: one <name>.bin per sweep, float32 rows (x, y, z, intensity, time_lag) in the sweep's
// lidar frame (metres, seconds; the cloud the network reads, earlier sweeps already accumulated
// into it), streamed in name order; optionally poses.txt, one line per sweep with the 16 numbers of
// its 4x4 world_from_lidar (row-major); without it the sensor is static.
// OUT_DIR: per sweep <name>.json (the kept boxes) and <name>.labels.npy (uint8 label 1..16 of
// every point, in file order). docs/deployment.md describes the steps and the formats.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace fs = std::filesystem;
using torch::indexing::Slice;

namespace {

// ---------------------------------------------------------------------------------------------
// The package's metadata (polarstream/export/sector_package.py: package_metadata).

struct LayerShape {
  int64_t channels, rows, cols;  // of the conv's full-sweep input
};

struct PackageInfo {
  int64_t num_sectors;
  std::string context;  // none, trailing or bidirectional
  std::vector<LayerShape> layers;
  torch::Dtype point_dtype, activation_dtype;
  torch::Device device{torch::kCPU};
  double theta_min, theta_range, score_threshold, nms_iou;
  bool per_class_nms;
  std::string nms_mode;  // union, fixed or sector
  int64_t max_boxes_per_sector;
  std::vector<std::string> classes;
};

std::vector<std::string> split(const std::string& text, char separator) {
  std::vector<std::string> parts;
  std::stringstream stream(text);
  for (std::string part; std::getline(stream, part, separator);) parts.push_back(part);
  return parts;
}

torch::Dtype dtype_named(const std::string& name) {
  static const std::map<std::string, torch::Dtype> dtypes{{"float64", torch::kFloat64},
                                                          {"float32", torch::kFloat32},
                                                          {"bfloat16", torch::kBFloat16},
                                                          {"float16", torch::kFloat16}};
  const auto found = dtypes.find(name);
  if (found == dtypes.end()) throw std::runtime_error("unknown dtype in the package: " + name);
  return found->second;
}

PackageInfo read_info(std::unordered_map<std::string, std::string> metadata) {
  const auto get = [&](const std::string& key) {
    const auto found = metadata.find(key);
    if (found == metadata.end())
      throw std::runtime_error("the package has no '" + key +
                               "' metadata: it is not a polarstream sector package "
                               "(polarstream export --format aoti)");
    return found->second;
  };
  if (get("polarstream_sector_package") != "1")
    throw std::runtime_error("unsupported sector package version " +
                             get("polarstream_sector_package"));
  PackageInfo info;
  info.num_sectors = std::stoll(get("num_sectors"));
  info.context = get("context");
  for (const auto& layer : split(get("layer_shapes"), ';')) {
    const auto v = split(layer, ',');
    info.layers.push_back({std::stoll(v.at(0)), std::stoll(v.at(1)), std::stoll(v.at(2))});
  }
  info.point_dtype = dtype_named(get("point_dtype"));
  info.activation_dtype = dtype_named(get("activation_dtype"));
  info.device = torch::Device(get("device"));
  info.theta_min = std::stod(get("theta_min"));
  info.theta_range = std::stod(get("theta_range"));
  info.score_threshold = std::stod(get("score_threshold"));
  info.nms_iou = std::stod(get("nms_iou"));
  info.per_class_nms = get("per_class_nms") == "1";
  info.nms_mode = get("nms_mode");
  info.max_boxes_per_sector = std::stoll(get("max_boxes_per_sector"));
  info.classes = split(get("classes"), ',');
  return info;
}

// ---------------------------------------------------------------------------------------------
// Geometry shared with polarstream/data/sectors.py and polarstream/streaming/runtime.py, written
// with the same libtorch operations in the same order, so that the points reach the network with
// the same bits as from Python.

// (x, y) of xy [N, 2] rotated counter-clockwise by angle (rad), in xy's dtype.
torch::Tensor rotate_xy(const torch::Tensor& xy, double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  const auto x = xy.select(1, 0), y = xy.select(1, 1);
  return torch::stack({x * c - y * s, x * s + y * c}, 1);
}

// Sector [N] int64 of each point: clamp(floor((atan2(y, x) - theta_min) / width), 0, n - 1).
torch::Tensor sector_of_points(const torch::Tensor& points, const PackageInfo& info) {
  const double width = info.theta_range / static_cast<double>(info.num_sectors);
  const auto theta = torch::atan2(points.select(1, 1), points.select(1, 0)).to(torch::kFloat64);
  return torch::floor((theta - info.theta_min) / width)
      .clamp(0, info.num_sectors - 1)
      .to(torch::kLong);
}

// (dx, dy, dyaw) [1, 3] float64 of p_prev = R(dyaw) p_cur + (dx, dy), from the two sweeps'
// world_from_lidar poses (rigid: the inverse of the previous one is its transpose).
torch::Tensor ego_motion(const torch::Tensor& previous_pose, const torch::Tensor& pose) {
  const auto rotation = previous_pose.index({Slice(0, 3), Slice(0, 3)});
  const auto translation = previous_pose.index({Slice(0, 3), 3});
  const auto prev_from_cur_rotation =
      torch::matmul(rotation.t(), pose.index({Slice(0, 3), Slice(0, 3)}));
  const auto prev_from_cur_translation =
      torch::matmul(rotation.t(), pose.index({Slice(0, 3), 3}) - translation);
  const double yaw = std::atan2(prev_from_cur_rotation[1][0].item<double>(),
                                prev_from_cur_rotation[0][0].item<double>());
  return torch::tensor({{prev_from_cur_translation[0].item<double>(),
                         prev_from_cur_translation[1].item<double>(), yaw}},
                       torch::kFloat64);
}

// ---------------------------------------------------------------------------------------------
// Context state (polarstream/streaming/context.py: StreamContext) for every backbone 3x3 conv.

class ContextState {
 public:
  ContextState(const PackageInfo& info) : info_(info) {
    const auto options = torch::TensorOptions().dtype(info.activation_dtype).device(info.device);
    for (const auto& layer : info.layers) {
      if (!enabled()) break;
      trailing_.push_back(torch::zeros({1, layer.channels, 1, layer.cols}, options));
      if (info.context != "bidirectional") continue;
      current_.push_back(torch::zeros({1, layer.channels, layer.rows, layer.cols}, options));
      previous_.push_back(torch::zeros({1, layer.channels, layer.rows, layer.cols}, options));
    }
  }

  bool enabled() const { return info_.context != "none"; }

  // Before sector `sector`: a gap clears the trailing rows and zeros the skipped sectors' rows.
  void begin_sector(int64_t sector) {
    if (sector != last_sector_ + 1) {
      for (auto& rows : trailing_) rows.zero_();
      zero_rows(last_sector_ + 1, sector);
    }
    last_sector_ = sector;
  }

  // The package inputs after (points, sector, ego): trailing rows, then the previous sweep.
  void append_inputs(std::vector<torch::Tensor>& inputs) const {
    if (!enabled()) return;
    inputs.insert(inputs.end(), trailing_.begin(), trailing_.end());
    if (info_.context == "bidirectional")
      inputs.insert(inputs.end(), previous_.begin(), previous_.end());
  }

  // Keeps the sector's conv inputs: their last rows trail the next sector, and in bidirectional
  // mode the whole input goes into this sweep's maps.
  void store(const std::vector<torch::Tensor>& conv_inputs, int64_t sector) {
    for (size_t l = 0; l < conv_inputs.size(); ++l) {
      const auto& x = conv_inputs[l];
      const int64_t h = x.size(2);
      trailing_[l].copy_(x.narrow(2, h - 1, 1));
      if (info_.context == "bidirectional") current_[l].narrow(2, sector * h, h).copy_(x);
    }
  }

  // Zeros the rows of sectors that never arrived; this sweep becomes the previous one.
  void end_sweep() {
    zero_rows(last_sector_ + 1, info_.num_sectors);
    if (info_.context == "bidirectional") std::swap(previous_, current_);
    for (auto& rows : trailing_) rows.zero_();
    last_sector_ = -1;
  }

 private:
  void zero_rows(int64_t first, int64_t end) {
    for (auto& map : current_) {
      const int64_t h = map.size(2) / info_.num_sectors;
      for (int64_t s = first; s < end; ++s) map.narrow(2, s * h, h).zero_();
    }
  }

  const PackageInfo& info_;
  std::vector<torch::Tensor> trailing_, current_, previous_;
  int64_t last_sector_ = -1;
};

// ---------------------------------------------------------------------------------------------
// Stateful NMS of one sweep (polarstream/ops/stateful_nms.py: StatefulNMS), on the ops library's
// polarstream::stateful_nms and polarstream::nms_bev.

struct Boxes {
  torch::Tensor boxes, velocities, scores, labels, ids;  // [K, 7], [K, 2], [K], [K], [K]

  Boxes select(const torch::Tensor& index) const {
    return {boxes.index_select(0, index), velocities.index_select(0, index),
            scores.index_select(0, index), labels.index_select(0, index), ids.index_select(0, index)};
  }
};

Boxes concatenated(const Boxes& a, const Boxes& b) {
  return {torch::cat({a.boxes, b.boxes}), torch::cat({a.velocities, b.velocities}),
          torch::cat({a.scores, b.scores}), torch::cat({a.labels, b.labels}),
          torch::cat({a.ids, b.ids})};
}

class SweepBoxes {
 public:
  explicit SweepBoxes(const PackageInfo& info)
      : info_(info),
        stateful_nms_(c10::Dispatcher::singleton()
                          .findSchemaOrThrow("polarstream::stateful_nms", "")
                          .typed<std::tuple<at::Tensor, at::Tensor, at::Tensor>(
                              const at::Tensor&, const at::Tensor&,
                              const std::optional<at::Tensor>&, const at::Tensor&,
                              const at::Tensor&, const std::optional<at::Tensor>&, double, bool,
                              std::optional<int64_t>)>()),
        nms_bev_(c10::Dispatcher::singleton()
                     .findSchemaOrThrow("polarstream::nms_bev", "")
                     .typed<at::Tensor(const at::Tensor&, const at::Tensor&, double,
                                       const std::optional<at::Tensor>&)>()) {}

  void reset() {
    kept_.reset();
    sectors_ = 0;
    candidates_ = 0;
  }

  // Adds a sector's candidates (sweep frame; ids are filled in here).
  void update(Boxes candidates) {
    const int64_t n = candidates.boxes.size(0);
    candidates.ids = torch::arange(candidates_, candidates_ + n, candidates.labels.options());
    if (!kept_) kept_ = candidates.select(candidates.ids.narrow(0, 0, 0));
    const int64_t k = kept_->boxes.size(0);
    torch::Tensor keep;
    const auto labels = [&](const torch::Tensor& l) {
      return info_.per_class_nms ? std::optional<at::Tensor>(l) : std::nullopt;
    };
    if (info_.nms_mode == "sector") {
      auto fresh = nms_bev_.call(candidates.boxes, candidates.scores, info_.nms_iou,
                                 labels(candidates.labels));
      fresh = fresh.narrow(0, 0, std::min(fresh.size(0), info_.max_boxes_per_sector));
      keep = torch::cat({torch::arange(k, fresh.options()), fresh + k});
    } else {
      const int64_t cap = info_.max_boxes_per_sector * (sectors_ + 1);
      keep = std::get<0>(stateful_nms_.call(kept_->boxes, kept_->scores, labels(kept_->labels),
                                            candidates.boxes, candidates.scores,
                                            labels(candidates.labels), info_.nms_iou,
                                            info_.nms_mode == "fixed", cap));
    }
    kept_ = concatenated(*kept_, candidates).select(keep);
    sectors_ += 1;
    candidates_ += n;
  }

  // The boxes kept so far, in rank order.
  const Boxes& kept() const { return *kept_; }

 private:
  const PackageInfo& info_;
  c10::TypedOperatorHandle<std::tuple<at::Tensor, at::Tensor, at::Tensor>(
      const at::Tensor&, const at::Tensor&, const std::optional<at::Tensor>&, const at::Tensor&,
      const at::Tensor&, const std::optional<at::Tensor>&, double, bool, std::optional<int64_t>)>
      stateful_nms_;
  c10::TypedOperatorHandle<at::Tensor(const at::Tensor&, const at::Tensor&, double,
                                      const std::optional<at::Tensor>&)>
      nms_bev_;
  std::optional<Boxes> kept_;
  int64_t sectors_ = 0, candidates_ = 0;
};

// ---------------------------------------------------------------------------------------------
// The stream: one package call per sector, then the candidates' rotation, threshold and NMS.

struct SweepOutput {
  Boxes boxes;           // kept boxes in rank order, sweep frame
  torch::Tensor labels;  // [N] int64 per point of the cloud, in input order
  std::vector<double> sector_ms;
};

class SectorStream {
 public:
  SectorStream(torch::inductor::AOTIModelPackageLoader& package, const PackageInfo& info)
      : package_(package), info_(info), context_(info), boxes_(info) {}

  SweepOutput stream_sweep(const torch::Tensor& cloud, const torch::Tensor& pose) {
    const auto ego = previous_pose_ ? ego_motion(*previous_pose_, pose)
                                    : torch::zeros({1, 3}, torch::kFloat64);
    const auto sectors = sector_of_points(cloud, info_);
    SweepOutput out;
    out.labels = torch::zeros({cloud.size(0)}, torch::kLong);
    boxes_.reset();
    for (int64_t sector = 0; sector < info_.num_sectors; ++sector) {
      const auto indices = torch::nonzero(sectors == sector).flatten();
      const auto start = std::chrono::steady_clock::now();
      const auto labels = process_sector(cloud.index_select(0, indices), sector, ego);
      out.sector_ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
              .count());
      out.labels.index_put_({indices}, labels);
    }
    context_.end_sweep();
    previous_pose_ = pose;
    out.boxes = boxes_.kept();
    return out;
  }

 private:
  // Runs sector `sector` of points [N, 5] (sweep frame); returns their labels [N] (CPU).
  torch::Tensor process_sector(const torch::Tensor& points, int64_t sector,
                               const torch::Tensor& ego) {
    const double angle = info_.num_sectors > 1
                             ? static_cast<double>(sector) *
                                   (info_.theta_range / static_cast<double>(info_.num_sectors))
                             : 0.0;
    const auto device_points = points.to(info_.device, info_.point_dtype);
    const auto canonical = torch::cat(
        {rotate_xy(device_points.narrow(1, 0, 2), -angle), device_points.narrow(1, 2, 3)}, 1);
    context_.begin_sector(sector);
    std::vector<torch::Tensor> inputs{canonical.contiguous(),
                                      torch::tensor(sector, torch::kLong).to(info_.device),
                                      ego.to(info_.device)};
    context_.append_inputs(inputs);
    const auto outputs = package_.run(inputs);
    if (context_.enabled())
      context_.store({outputs.begin() + 6, outputs.end()}, sector);

    // Candidates above the threshold, rotated from the canonical frame into the sweep frame.
    const auto keep = torch::nonzero(outputs[2] > info_.score_threshold).flatten();
    Boxes candidates{outputs[0].index_select(0, keep), outputs[1].index_select(0, keep),
                     outputs[2].index_select(0, keep), outputs[3].index_select(0, keep), {}};
    auto boxes = candidates.boxes.clone();
    boxes.narrow(1, 0, 2).copy_(rotate_xy(candidates.boxes.narrow(1, 0, 2), angle));
    boxes.select(1, 6).copy_(torch::remainder(candidates.boxes.select(1, 6) + angle + M_PI,
                                              2 * M_PI) -
                             M_PI);
    candidates.boxes = boxes;
    candidates.velocities = rotate_xy(candidates.velocities, angle);
    boxes_.update(candidates);
    return outputs[4].to(torch::kCPU);
  }

  torch::inductor::AOTIModelPackageLoader& package_;
  const PackageInfo& info_;
  ContextState context_;
  SweepBoxes boxes_;
  std::optional<torch::Tensor> previous_pose_;
};

// ---------------------------------------------------------------------------------------------
// Files.

torch::Tensor read_cloud(const fs::path& path) {
  std::ifstream file(path, std::ios::binary | std::ios::ate);
  if (!file) throw std::runtime_error("cannot read " + path.string());
  const auto bytes = static_cast<int64_t>(file.tellg());
  if (bytes % (5 * sizeof(float)) != 0)
    throw std::runtime_error(path.string() + " is not float32 rows of 5 values (x, y, z, "
                             "intensity, time_lag): " + std::to_string(bytes) + " bytes");
  auto cloud = torch::empty({bytes / static_cast<int64_t>(5 * sizeof(float)), 5}, torch::kFloat32);
  file.seekg(0);
  file.read(reinterpret_cast<char*>(cloud.data_ptr<float>()), bytes);
  return cloud;
}

std::vector<torch::Tensor> read_poses(const fs::path& path, size_t count) {
  std::vector<torch::Tensor> poses;
  if (!fs::exists(path)) {
    for (size_t i = 0; i < count; ++i) poses.push_back(torch::eye(4, torch::kFloat64));
    return poses;
  }
  std::ifstream file(path);
  for (std::string line; std::getline(file, line);) {
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    std::istringstream values(line);
    std::vector<double> pose(16);
    for (auto& v : pose)
      if (!(values >> v)) throw std::runtime_error(path.string() + ": a pose needs 16 numbers");
    poses.push_back(torch::tensor(pose, torch::kFloat64).reshape({4, 4}));
  }
  if (poses.size() != count)
    throw std::runtime_error(path.string() + " has " + std::to_string(poses.size()) +
                             " poses for " + std::to_string(count) + " sweeps");
  return poses;
}

void write_boxes(const fs::path& path, const std::string& name, const Boxes& kept,
                 const PackageInfo& info, const std::vector<double>& sector_ms) {
  std::ofstream file(path);
  const auto boxes = kept.boxes.to(torch::kCPU, torch::kFloat64).contiguous();
  const auto velocities = kept.velocities.to(torch::kCPU, torch::kFloat64).contiguous();
  const auto scores = kept.scores.to(torch::kCPU, torch::kFloat64).contiguous();
  const auto labels = kept.labels.to(torch::kCPU).contiguous();
  const auto ids = kept.ids.to(torch::kCPU).contiguous();
  char number[32];
  const auto num = [&](double v) {
    std::snprintf(number, sizeof(number), "%.9g", v);
    return std::string(number);
  };
  file << "{\"sweep\": \"" << name << "\", \"sector_ms\": [";
  for (size_t i = 0; i < sector_ms.size(); ++i) file << (i ? ", " : "") << num(sector_ms[i]);
  file << "], \"boxes\": [";
  const auto box = boxes.accessor<double, 2>();
  const auto velocity = velocities.accessor<double, 2>();
  for (int64_t i = 0; i < boxes.size(0); ++i) {
    const auto b = box[i];
    const auto v = velocity[i];
    file << (i ? ", " : "") << "{\"id\": " << ids[i].item<int64_t>() << ", \"centre\": ["
         << num(b[0]) << ", " << num(b[1]) << ", " << num(b[2]) << "], \"size\": [" << num(b[3])
         << ", " << num(b[4]) << ", " << num(b[5]) << "], \"yaw\": " << num(b[6])
         << ", \"velocity\": [" << num(v[0]) << ", " << num(v[1])
         << "], \"score\": " << num(scores[i].item<double>()) << ", \"class\": \""
         << info.classes.at(labels[i].item<int64_t>()) << "\"}";
  }
  file << "]}\n";
}

// uint8 labels [N] as a .npy file (format version 1.0).
void write_labels(const fs::path& path, const torch::Tensor& labels) {
  const auto values = labels.to(torch::kUInt8).contiguous();
  std::string header = "{'descr': '|u1', 'fortran_order': False, 'shape': (" +
                       std::to_string(values.size(0)) + ",), }";
  header.append(64 - (10 + header.size() + 1) % 64, ' ');
  header += '\n';
  std::ofstream file(path, std::ios::binary);
  const uint16_t length = static_cast<uint16_t>(header.size());
  file.write("\x93NUMPY\x01\x00", 8);
  file.put(static_cast<char>(length & 0xff)).put(static_cast<char>(length >> 8));
  file << header;
  file.write(reinterpret_cast<const char*>(values.data_ptr<uint8_t>()), values.numel());
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 4) {
    std::cerr << "usage: " << argv[0] << " PACKAGE.pt2 CLOUDS_DIR OUT_DIR\n";
    return 2;
  }
  try {
    torch::NoGradGuard no_grad;
    torch::inductor::AOTIModelPackageLoader package(argv[1]);
    const PackageInfo info = read_info(package.get_metadata());
    std::vector<fs::path> clouds;
    for (const auto& entry : fs::directory_iterator(argv[2]))
      if (entry.path().extension() == ".bin") clouds.push_back(entry.path());
    std::sort(clouds.begin(), clouds.end());
    if (clouds.empty()) throw std::runtime_error(std::string("no .bin clouds in ") + argv[2]);
    const auto poses = read_poses(fs::path(argv[2]) / "poses.txt", clouds.size());
    fs::create_directories(argv[3]);
    SectorStream stream(package, info);
    for (size_t i = 0; i < clouds.size(); ++i) {
      const std::string name = clouds[i].stem().string();
      const SweepOutput out = stream.stream_sweep(read_cloud(clouds[i]), poses[i]);
      write_boxes(fs::path(argv[3]) / (name + ".json"), name, out.boxes, info, out.sector_ms);
      write_labels(fs::path(argv[3]) / (name + ".labels.npy"), out.labels);
      std::cout << name << ": " << out.boxes.boxes.size(0) << " boxes, " << out.labels.size(0)
                << " points\n";
    }
  } catch (const std::exception& error) {
    std::cerr << "error: " << error.what() << "\n";
    return 1;
  }
  return 0;
}
