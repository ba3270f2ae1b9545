// A Ceres 2.1 peer of par4's distance identification (Corbel et al., eq. 19) on
// fixtures/campaign_a: the paper's 22 parameters from the distances between measured points,
// from the nominal geometry, with each point's pose found by the forward kinematics (Newton on
// the closure equations) and its sensitivity dx/dK = -(df/dx)^-1 df/dK from the closure
// equations differentiated by Ceres' automatic differentiation (ceres::Jet).
//
// Conventions are par4's (docs/model.md, crates/par4-model):
//   u_i = (cos alpha_i, sin alpha_i, 0), phi_i = q_i + q_offset_i,
//   A_i = P_i + arm_i (cos(phi_i) u_i - sin(phi_i) z0),
//   B'_0 = B'_1 = (X, Y, Z), B'_2 = B'_3 = (X - h sin theta, Y + h cos theta, Z),
//   f_i = |A_i - B'_i|^2 - forearm_i^2 = 0;
// the forward kinematics follows the assembly mode of the home pose (0, -50, -300, 0) by
// continuation along the straight joint path, then warm-starts every later evaluation from the
// previous one, as par4 does.
//
// Not built by cargo. Build and run commands: README.md in this folder.

#include <ceres/ceres.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

namespace {

constexpr int kParameters = 29;  // par4's vector order: 7 per chain, then h (index 28).
constexpr int kIdentified = 22;  // the paper's default: all but xp0, yp0, zp0 and the alphas.
constexpr int kIdentifiedIndex[kIdentified] = {4,  5,  6,  7,  8,  9,  11, 12, 13, 14, 15,
                                               16, 18, 19, 20, 21, 22, 23, 25, 26, 27, 28};
constexpr const char* kNames[kParameters] = {
    "xp0", "yp0", "zp0", "alpha0", "q_offset0", "arm0", "forearm0",
    "xp1", "yp1", "zp1", "alpha1", "q_offset1", "arm1", "forearm1",
    "xp2", "yp2", "zp2", "alpha2", "q_offset2", "arm2", "forearm2",
    "xp3", "yp3", "zp3", "alpha3", "q_offset3", "arm3", "forearm3", "h"};

bool IsAngle(int index) {
  return index < 28 && (index % 7 == 3 || index % 7 == 4);
}

[[noreturn]] void Fail(const std::string& message) {
  std::cerr << "error: " << message << "\n";
  std::exit(1);
}

// A geometry file of par4 (top-level h, four [[chain]] tables; mm and degrees) as the vector
// of 29 parameters in mm and radians.
std::vector<double> LoadGeometry(const std::string& path) {
  std::ifstream in(path);
  if (!in) Fail("cannot read " + path);
  std::vector<double> k(kParameters, NAN);
  const char* keys[7] = {"xp", "yp", "zp", "alpha", "q_offset", "arm", "forearm"};
  int chain = -1;
  std::string line;
  while (std::getline(in, line)) {
    line = line.substr(0, line.find('#'));
    if (line.find("[[chain]]") != std::string::npos) {
      ++chain;
      continue;
    }
    const auto eq = line.find('=');
    if (eq == std::string::npos) continue;
    std::string key = line.substr(0, eq);
    key.erase(std::remove_if(key.begin(), key.end(), ::isspace), key.end());
    const double value = std::stod(line.substr(eq + 1));
    if (key == "h" && chain < 0) {
      k[28] = value;
      continue;
    }
    if (key == "tilt") {
      if (value != 0.0) Fail(path + ": tilted axes are outside this peer");
      continue;
    }
    int column = -1;
    for (int j = 0; j < 7; ++j)
      if (key == keys[j]) column = j;
    if (column < 0 || chain < 0 || chain > 3) Fail(path + ": unexpected key " + key);
    k[7 * chain + column] = value;
  }
  for (int i = 0; i < kParameters; ++i) {
    if (std::isnan(k[i])) Fail(path + ": missing " + kNames[i]);
    if (IsAngle(i)) k[i] *= M_PI / 180.0;
  }
  return k;
}

struct Shot {
  double q[4];  // rad
  double m[3];  // mm, tracker frame
};

std::vector<Shot> LoadCampaign(const std::string& path) {
  std::ifstream in(path);
  if (!in) Fail("cannot read " + path);
  std::string line;
  std::getline(in, line);
  if (line.rfind("q0,q1,q2,q3,x,y,z", 0) != 0) Fail(path + ": expected columns q0..q3,x,y,z");
  std::vector<Shot> shots;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    std::stringstream s(line);
    Shot shot;
    std::string cell;
    for (int c = 0; c < 7; ++c) {
      if (!std::getline(s, cell, ',')) Fail(path + ": short row " + line);
      const double v = std::stod(cell);
      if (c < 4)
        shot.q[c] = v * M_PI / 180.0;
      else
        shot.m[c - 4] = v;
    }
    shots.push_back(shot);
  }
  return shots;
}

// The closure residuals f_i(x, q, K) for a pose x = (X, Y, Z, theta), in mm^2. The alphas are
// never identified here, so their sines and cosines come in as numbers.
template <typename T>
void Closure(const T* k, const double* cos_alpha, const double* sin_alpha, const T* x,
             const double* q, T* f) {
  using std::cos;
  using std::sin;
  const T st = sin(x[3]), ct = cos(x[3]);
  for (int i = 0; i < 4; ++i) {
    const T* c = k + 7 * i;
    const T phi = T(q[i]) + c[4];
    const T arm_cos = c[5] * cos(phi);
    const T a[3] = {c[0] + arm_cos * cos_alpha[i], c[1] + arm_cos * sin_alpha[i],
                    c[2] - c[5] * sin(phi)};
    const T b[3] = {i < 2 ? x[0] : x[0] - k[28] * st, i < 2 ? x[1] : x[1] + k[28] * ct, x[2]};
    const T e[3] = {a[0] - b[0], a[1] - b[1], a[2] - b[2]};
    f[i] = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] - c[6] * c[6];
  }
}

// The arm tips of the closure, precomputed once per shot and geometry for the Newton loops.
struct Tips {
  double a[4][3];
  double forearm_sq[4];
};

Tips ArmTips(const double* k, const double* q) {
  Tips t;
  for (int i = 0; i < 4; ++i) {
    const double* c = k + 7 * i;
    const double phi = q[i] + c[4];
    t.a[i][0] = c[0] + c[5] * std::cos(phi) * std::cos(c[3]);
    t.a[i][1] = c[1] + c[5] * std::cos(phi) * std::sin(c[3]);
    t.a[i][2] = c[2] - c[5] * std::sin(phi);
    t.forearm_sq[i] = c[6] * c[6];
  }
  return t;
}

// f and df/dx at x.
void ClosureAndPoseJacobian(const Tips& t, double h, const double* x, Eigen::Vector4d* f,
                            Eigen::Matrix4d* dfdx) {
  const double st = std::sin(x[3]), ct = std::cos(x[3]);
  for (int i = 0; i < 4; ++i) {
    const double b[3] = {i < 2 ? x[0] : x[0] - h * st, i < 2 ? x[1] : x[1] + h * ct, x[2]};
    const double e[3] = {t.a[i][0] - b[0], t.a[i][1] - b[1], t.a[i][2] - b[2]};
    (*f)(i) = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] - t.forearm_sq[i];
    (*dfdx)(i, 0) = -2.0 * e[0];
    (*dfdx)(i, 1) = -2.0 * e[1];
    (*dfdx)(i, 2) = -2.0 * e[2];
    (*dfdx)(i, 3) = i < 2 ? 0.0 : 2.0 * h * (e[0] * ct + e[1] * st);
  }
}

// Newton on the closure from `x` (in place) until the step is below `tolerance` (mm, with the
// rotation weighted by h), or, after two steps, until their quadratic rate puts the error left
// below a hundredth of it; false when it fails. `det` is
// det(df/dx) at the last iterate.
bool Newton(const double* k, const double* q, double* x, double tolerance, int max_iterations,
            double* det) {
  const Tips t = ArmTips(k, q);
  const double h = k[28];
  Eigen::Vector4d f;
  Eigen::Matrix4d dfdx;
  double previous = INFINITY;
  for (int it = 0; it < max_iterations; ++it) {
    ClosureAndPoseJacobian(t, h, x, &f, &dfdx);
    const Eigen::PartialPivLU<Eigen::Matrix4d> lu(dfdx);
    *det = lu.determinant();
    if (!(std::abs(*det) > 1e-12 * dfdx.rowwise().norm().prod())) return false;
    const Eigen::Vector4d step = lu.solve(-f);
    if (!step.allFinite()) return false;
    for (int j = 0; j < 4; ++j) x[j] += step(j);
    const double moved = std::max(step.head<3>().norm(), std::abs(h * step(3)));
    const double remaining = moved * moved * (moved / (previous * previous));
    if (moved <= tolerance || (it > 0 && moved < 1e-3 && remaining <= 0.01 * tolerance)) return true;
    if (moved > 1e6) return false;
    previous = moved;
  }
  return false;
}

// The IKM of chain i at the home pose, the root par4 takes there (the smaller |phi|).
bool HomeJoints(const double* k, const double* home, double* q) {
  for (int i = 0; i < 4; ++i) {
    const double* c = k + 7 * i;
    const double st = std::sin(home[3]), ct = std::cos(home[3]);
    const double b[3] = {i < 2 ? home[0] : home[0] - k[28] * st,
                         i < 2 ? home[1] : home[1] + k[28] * ct, home[2]};
    const double d[3] = {b[0] - c[0], b[1] - c[1], b[2] - c[2]};
    // I sin(phi) + J cos(phi) + K = 0 with I = 2 l d_z, J = -2 l (d . u), K = l^2 - L^2 + |d|^2.
    const double I = 2.0 * c[5] * d[2];
    const double J = -2.0 * c[5] * (d[0] * std::cos(c[3]) + d[1] * std::sin(c[3]));
    const double K = c[5] * c[5] - c[6] * c[6] + d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    const double disc = I * I + J * J - K * K;
    if (disc < 0.0) return false;
    double best = NAN;
    for (const double sign : {1.0, -1.0}) {
      const double phi = 2.0 * std::atan2(-I + sign * std::sqrt(disc), K - J);
      if (std::isnan(best) || std::abs(phi) < std::abs(best)) best = phi;
    }
    q[i] = best - c[4];
  }
  return true;
}

// df/dx and df/dq (diagonal) at a pose, for the continuation's predictor.
void Tangent(const double* k, const double* q, const double* x, Eigen::Matrix4d* dfdx,
             Eigen::Vector4d* dfdq) {
  const Tips t = ArmTips(k, q);
  Eigen::Vector4d f;
  ClosureAndPoseJacobian(t, k[28], x, &f, dfdx);
  const double st = std::sin(x[3]), ct = std::cos(x[3]);
  for (int i = 0; i < 4; ++i) {
    const double* c = k + 7 * i;
    const double b[3] = {i < 2 ? x[0] : x[0] - k[28] * st, i < 2 ? x[1] : x[1] + k[28] * ct,
                         x[2]};
    const double e[3] = {t.a[i][0] - b[0], t.a[i][1] - b[1], t.a[i][2] - b[2]};
    const double phi = q[i] + c[4];
    // dA/dphi = -l (sin(phi) u + cos(phi) z0).
    const double da[3] = {-c[5] * std::sin(phi) * std::cos(c[3]),
                          -c[5] * std::sin(phi) * std::sin(c[3]), -c[5] * std::cos(phi)};
    (*dfdq)(i) = 2.0 * (e[0] * da[0] + e[1] * da[1] + e[2] * da[2]);
  }
}

// The cold FKM: continuation from the home pose along the straight joint path, a step refused
// (and halved) when Newton fails, corrects by more than the predicted motion, or lands in
// another assembly mode (det(df/dx) changes sign); then Newton to 1e-10 mm.
bool ColdFkm(const double* k, const double* home, const double* home_q, const double* target,
             double* x) {
  double pose[4] = {home[0], home[1], home[2], home[3]};
  double q[4] = {home_q[0], home_q[1], home_q[2], home_q[3]};
  Eigen::Matrix4d dfdx;
  Eigen::Vector4d dfdq;
  Tangent(k, q, pose, &dfdx, &dfdq);
  double det = dfdx.determinant();
  double fraction = 0.0, step = 0.5;
  const double h = k[28];
  auto norm = [h](const double* v) {
    return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + h * h * v[3] * v[3]);
  };
  while (fraction < 1.0) {
    const double next = std::min(fraction + step, 1.0);
    double q_next[4], rhs_v[4];
    for (int i = 0; i < 4; ++i) {
      q_next[i] = home_q[i] + next * (target[i] - home_q[i]);
      rhs_v[i] = -dfdq(i) * (q_next[i] - q[i]);
    }
    const Eigen::Vector4d motion =
        dfdx.partialPivLu().solve(Eigen::Map<Eigen::Vector4d>(rhs_v));
    double predicted[4], corrected[4];
    for (int j = 0; j < 4; ++j) predicted[j] = corrected[j] = pose[j] + motion(j);
    double corrected_det = 0.0;
    bool ok = motion.allFinite() && Newton(k, q_next, corrected, 1e-7, 8, &corrected_det);
    if (ok) {
      const double delta[4] = {corrected[0] - predicted[0], corrected[1] - predicted[1],
                               corrected[2] - predicted[2], corrected[3] - predicted[3]};
      const double m[4] = {motion(0), motion(1), motion(2), motion(3)};
      ok = norm(delta) <= norm(m) + 1e-6 && (corrected_det > 0) == (det > 0);
    }
    if (ok) {
      std::copy(corrected, corrected + 4, pose);
      std::copy(q_next, q_next + 4, q);
      fraction = next;
      Tangent(k, q, pose, &dfdx, &dfdq);
      det = dfdx.determinant();
      step = std::min(2.0 * step, 1.0);
    } else {
      step *= 0.5;
      if (step < 1e-5) return false;
    }
  }
  std::copy(pose, pose + 4, x);
  double final_det;
  return Newton(k, target, x, 1e-10, 30, &final_det);
}

// Before each evaluation Ceres asks this callback to bring every shot's pose (warm Newton from
// the last evaluation) and, when Jacobians are wanted, its sensitivity dp/dK to the new
// parameters; the pair residuals then only read them.
class PoseCache : public ceres::EvaluationCallback {
 public:
  PoseCache(const std::vector<double>& nominal, const double* identified,
            const std::vector<Shot>& shots, std::vector<std::array<double, 4>> start)
      : k_(nominal), identified_(identified), shots_(shots), poses_(std::move(start)),
        sensitivity_(shots.size()) {}

  void PrepareForEvaluation(bool evaluate_jacobians, bool new_evaluation_point) override {
    if (new_evaluation_point) {
      for (int j = 0; j < kIdentified; ++j) k_[kIdentifiedIndex[j]] = identified_[j];
      valid_ = true;
      have_jacobians_ = false;
      for (size_t s = 0; s < shots_.size() && valid_; ++s) {
        double det;
        valid_ = Newton(k_.data(), shots_[s].q, poses_[s].data(), 1e-10, 30, &det);
      }
    }
    if (evaluate_jacobians && valid_ && !have_jacobians_) {
      using Jet = ceres::Jet<double, 4 + kIdentified>;
      Jet k[kParameters];
      for (int i = 0; i < kParameters; ++i) k[i] = Jet(k_[i]);
      for (int j = 0; j < kIdentified; ++j) k[kIdentifiedIndex[j]].v[4 + j] = 1.0;
      double cos_alpha[4], sin_alpha[4];
      for (int i = 0; i < 4; ++i) {
        cos_alpha[i] = std::cos(k_[7 * i + 3]);
        sin_alpha[i] = std::sin(k_[7 * i + 3]);
      }
      for (size_t s = 0; s < shots_.size(); ++s) {
        Jet x[4], f[4];
        for (int c = 0; c < 4; ++c) x[c] = Jet(poses_[s][c], c);
        Closure(k, cos_alpha, sin_alpha, x, shots_[s].q, f);
        Eigen::Matrix4d dfdx;
        Eigen::Matrix<double, 4, kIdentified> dfdk;
        for (int i = 0; i < 4; ++i) {
          dfdx.row(i) = f[i].v.head<4>().transpose();
          dfdk.row(i) = f[i].v.tail<kIdentified>().transpose();
        }
        const Eigen::Matrix<double, 4, kIdentified> dxdk = -dfdx.inverse() * dfdk;
        sensitivity_[s] = dxdk.topRows<3>();
      }
      have_jacobians_ = true;
    }
  }

  bool valid() const { return valid_; }
  const std::array<double, 4>& pose(size_t s) const { return poses_[s]; }
  const Eigen::Matrix<double, 3, kIdentified>& sensitivity(size_t s) const {
    return sensitivity_[s];
  }

 private:
  std::vector<double> k_;
  const double* identified_;
  const std::vector<Shot>& shots_;
  std::vector<std::array<double, 4>> poses_;
  std::vector<Eigen::Matrix<double, 3, kIdentified>> sensitivity_;
  bool valid_ = false;
  bool have_jacobians_ = false;
};

// r_k = |p_a - p_b| - D^r_k (eq. 19), dr_k/dK = u^T (dp_a/dK - dp_b/dK).
class PairDistance : public ceres::SizedCostFunction<1, kIdentified> {
 public:
  PairDistance(const PoseCache* cache, size_t a, size_t b, double measured)
      : cache_(cache), a_(a), b_(b), measured_(measured) {}

  bool Evaluate(double const* const* /*parameters*/, double* residuals,
                double** jacobians) const override {
    if (!cache_->valid()) return false;
    const auto& pa = cache_->pose(a_);
    const auto& pb = cache_->pose(b_);
    const Eigen::Vector3d d(pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]);
    const double length = d.norm();
    residuals[0] = length - measured_;
    if (jacobians != nullptr && jacobians[0] != nullptr) {
      const Eigen::Matrix<double, 1, kIdentified> row =
          (d / length).transpose() * (cache_->sensitivity(a_) - cache_->sensitivity(b_));
      Eigen::Map<Eigen::Matrix<double, 1, kIdentified>> out(jacobians[0]);
      out = row;
    }
    return true;
  }

 private:
  const PoseCache* cache_;
  size_t a_, b_;
  double measured_;
};

struct Options {
  std::string fixtures = "fixtures";
  std::string pairs = "consecutive";
  ceres::LinearSolverType linear_solver = ceres::DENSE_QR;
  int repetitions = 200;
  int threads = 1;
  double function_tolerance = 1e-12;
  double parameter_tolerance = 1e-12;
  double gradient_tolerance = 0.0;
  std::string compare;
};

Options ParseArguments(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) Fail(arg + " needs a value");
      return argv[++i];
    };
    if (arg == "--fixtures") {
      o.fixtures = value();
    } else if (arg == "--pairs") {
      o.pairs = value();
      if (o.pairs != "consecutive" && o.pairs != "all") Fail("--pairs consecutive|all");
    } else if (arg == "--linear-solver") {
      if (!ceres::StringToLinearSolverType(value(), &o.linear_solver))
        Fail("unknown linear solver (DENSE_QR, DENSE_NORMAL_CHOLESKY, ...)");
    } else if (arg == "--repetitions") {
      o.repetitions = std::stoi(value());
    } else if (arg == "--threads") {
      o.threads = std::stoi(value());
    } else if (arg == "--function-tolerance") {
      o.function_tolerance = std::stod(value());
    } else if (arg == "--parameter-tolerance") {
      o.parameter_tolerance = std::stod(value());
    } else if (arg == "--gradient-tolerance") {
      o.gradient_tolerance = std::stod(value());
    } else if (arg == "--compare") {
      o.compare = value();
    } else {
      Fail("unknown argument " + arg + " (see README.md)");
    }
  }
  return o;
}

struct Outcome {
  std::vector<double> k;
  ceres::Solver::Summary summary;
  double seconds;
};

// One identification from the nominal, as timed: the cold FKM of every shot, the problem,
// the solve.
__attribute__((noinline)) Outcome Identify(const Options& o, const std::vector<double>& nominal,
                 const std::vector<Shot>& shots,
                 const std::vector<std::pair<size_t, size_t>>& pairs) {
  const auto started = std::chrono::steady_clock::now();
  const double home[4] = {0.0, -50.0, -300.0, 0.0};
  double home_q[4];
  if (!HomeJoints(nominal.data(), home, home_q)) Fail("the nominal cannot reach its home pose");
  std::vector<std::array<double, 4>> start(shots.size());
  for (size_t s = 0; s < shots.size(); ++s)
    if (!ColdFkm(nominal.data(), home, home_q, shots[s].q, start[s].data()))
      Fail("the nominal cannot assemble row " + std::to_string(s + 1));
  double identified[kIdentified];
  for (int j = 0; j < kIdentified; ++j) identified[j] = nominal[kIdentifiedIndex[j]];
  PoseCache cache(nominal, identified, shots, std::move(start));
  ceres::Problem::Options problem_options;
  problem_options.evaluation_callback = &cache;
  ceres::Problem problem(problem_options);
  for (const auto& [a, b] : pairs) {
    const double measured = (Eigen::Map<const Eigen::Vector3d>(shots[a].m) -
                             Eigen::Map<const Eigen::Vector3d>(shots[b].m))
                                .norm();
    problem.AddResidualBlock(new PairDistance(&cache, a, b, measured), nullptr, identified);
  }
  ceres::Solver::Options solver_options;
  solver_options.minimizer_type = ceres::TRUST_REGION;
  solver_options.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  solver_options.linear_solver_type = o.linear_solver;
  solver_options.function_tolerance = o.function_tolerance;
  solver_options.parameter_tolerance = o.parameter_tolerance;
  solver_options.gradient_tolerance = o.gradient_tolerance;
  solver_options.max_num_iterations = 200;
  solver_options.num_threads = o.threads;
  solver_options.logging_type = ceres::SILENT;
  Outcome out;
  ceres::Solve(solver_options, &problem, &out.summary);
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  out.k = nominal;
  for (int j = 0; j < kIdentified; ++j) out.k[kIdentifiedIndex[j]] = identified[j];
  return out;
}

// The largest difference over the 29 parameters, lengths (mm) and angles (deg) apart.
void PrintDifference(const std::string& what, const std::vector<double>& a,
                     const std::vector<double>& b) {
  double mm = 0.0, deg = 0.0;
  int worst_mm = 0, worst_deg = 0;
  for (int i = 0; i < kParameters; ++i) {
    const double d = std::abs(a[i] - b[i]);
    if (IsAngle(i) && d * 180.0 / M_PI > deg) {
      deg = d * 180.0 / M_PI;
      worst_deg = i;
    } else if (!IsAngle(i) && d > mm) {
      mm = d;
      worst_mm = i;
    }
  }
  std::printf("max difference from %s: %.2e mm (%s), %.2e deg (%s)\n", what.c_str(), mm,
              kNames[worst_mm], deg, kNames[worst_deg]);
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = ParseArguments(argc, argv);
  const std::vector<double> nominal = LoadGeometry(o.fixtures + "/par4_nominal.toml");
  const std::vector<Shot> shots = LoadCampaign(o.fixtures + "/campaign_a/points.csv");
  std::vector<std::pair<size_t, size_t>> pairs;
  if (o.pairs == "consecutive") {
    for (size_t s = 0; s + 1 < shots.size(); s += 2) pairs.emplace_back(s, s + 1);
  } else {
    for (size_t a = 0; a < shots.size(); ++a)
      for (size_t b = a + 1; b < shots.size(); ++b) pairs.emplace_back(a, b);
  }

  std::vector<double> seconds;
  Outcome outcome;
  for (int r = 0; r < std::max(o.repetitions, 1); ++r) {
    outcome = Identify(o, nominal, shots, pairs);
    seconds.push_back(outcome.seconds);
  }
  const ceres::Solver::Summary& s = outcome.summary;
  std::printf("ceres %s, %s pairs (%zu distances, %zu points, %d parameters), %s, %d thread(s)\n",
              CERES_VERSION_STRING, o.pairs.c_str(), pairs.size(), shots.size(), kIdentified,
              ceres::LinearSolverTypeToString(o.linear_solver), o.threads);
  std::printf("tolerances: function %.0e, parameter %.0e, gradient %.0e\n", o.function_tolerance,
              o.parameter_tolerance, o.gradient_tolerance);
  std::printf("termination %s after %d iterations (%d successful), sum of squares %.10e mm^2\n",
              ceres::TerminationTypeToString(s.termination_type),
              static_cast<int>(s.iterations.size()) - 1, s.num_successful_steps,
              2.0 * s.final_cost);
  const std::string optimum_file = o.pairs == "consecutive" ? "optimum_consecutive.toml"
                                                            : "optimum_all_pairs.toml";
  PrintDifference("the reference optimum (campaign_a/" + optimum_file + ")", outcome.k,
                  LoadGeometry(o.fixtures + "/campaign_a/" + optimum_file));
  if (!o.compare.empty()) PrintDifference(o.compare, outcome.k, LoadGeometry(o.compare));
  std::sort(seconds.begin(), seconds.end());
  const auto at = [&](double p) { return seconds[static_cast<size_t>(p * (seconds.size() - 1))]; };
  std::printf("time per identification over %zu repetitions: median %.4f ms (min %.4f, "
              "quartiles %.4f - %.4f, max %.4f)\n",
              seconds.size(), 1e3 * at(0.5), 1e3 * seconds.front(), 1e3 * at(0.25),
              1e3 * at(0.75), 1e3 * seconds.back());
  return 0;
}
