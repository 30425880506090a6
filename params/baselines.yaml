# Baselines (STUDY.md section 8), read by gaitlib.baselines.
#
# Basis model (Embry et al.): Fourier series of order fourier_order in phase
# x Bernstein polynomials of degree speed_degree in normalised speed
# x Bernstein polynomials of degree incline_degree in normalised incline,
# fitted per joint by least squares weighted by 1/SE^2 on the training tasks.
#
# How the orders were chosen: gaitlib.baselines.cross_validate_basis, i.e.
# leave-one-task-out cross-validation over the 14 Case 1 training tasks only
# (never a test task), on the synthetic stand-in (write_synthetic with the
# study seed 42 -> load_incline_experiment -> compute_targets). Score: mean
# over held-out tasks and joints of g = max_i |mean - pred| / SE (eq. 13).
# Rule: the smallest model (fewest features) whose CV g_mean is within 0.5 %
# of the best in the grid below.
#
# Measured (SYNTHETIC data; selected rows of the 90 combinations; F = n_features;
# "rank-def." = some fold's design was rank deficient):
#   fourier speed incline    F   g_mean  g_max   hip   knee  ankle
#        15     0       2   93    2.892   9.59  1.58   4.78   2.31   best
#        12     0       2   75    2.895   9.58  1.58   4.78   2.32   <- chosen (+0.1 %)
#        10     0       2   63    2.920   9.42  1.64   4.77   2.35   (+1.0 %)
#         8     0       2   51    2.978   9.94  1.68   4.83   2.43
#        15     0       4  155    3.026   8.64  1.85   4.80   2.42
#        12     1       2  150    3.039  10.85  1.44   5.73   1.95   best with speed_degree 1
#        12     2       2  225    3.962  10.61  2.07   6.27   3.55   best with speed_degree 2
#        15     1       3  248    5.146  32.86  1.05  12.75   1.64
#        15     0       1   62    5.938  16.96  3.56   9.93   4.33   best with incline_degree 1
#        12     2       5  450    4.204  20.87  1.57   7.87   3.17   rank-def.
#        4      2       1   54   10.133  31.46  5.17  17.83   7.40   worst
# Reading: the incline degree matters most (2 is clearly best: 1 is too stiff
# for the non-linear knee, 3 and up over-shoot when a corner or edge task is
# held out). speed_degree 0 (no speed dependence) beats 1 and 2 on held-out
# tasks: with 3 speeds in a checkerboard, a speed term mostly soaks up the
# incline misfit between the speed rows, so the CV does not support one here.
# Fourier order helps up to about 10 and is flat beyond (12 vs 15: 0.1 %).
# The CV took about 17 minutes on 2 shared cores; rerun it on real data
# before trusting these orders there.
basis:
  fourier_order: 12
  speed_degree: 0
  incline_degree: 2

# The grid searched (cross_validate_basis(..., default_cv_grid(params))).
cv:
  case: 1
  fourier_order: [4, 6, 8, 10, 12, 15]
  speed_degree: [0, 1, 2]
  incline_degree: [1, 2, 3, 4, 5]
