# Baselines (docs/study.md section 8), read by gaitlib.baselines.
#
# Basis model (Embry et al.): Fourier series of order fourier_order in phase
# x Bernstein polynomials of degree speed_degree in normalised speed
# x Bernstein polynomials of degree incline_degree in normalised incline,
# fitted per joint by least squares weighted by 1/SE^2 on the training tasks.
#
# The orders are not fixed here: every baselines run chooses them on the data at
# hand by leave-one-task-out cross-validation over that case's training tasks
# (never a test task), within this grid, and writes the CV table and the choice
# to baselines/case<k>/basis/cv.csv and orders.yaml (gaitlib.baselines.select_basis_orders).
# Rule: among the combinations with a full-rank design in every fold, the fewest
# features whose CV g_mean is within `tolerance` (relative) of the best.
cv:
  fourier_order: [4, 6, 8, 10, 12, 15]
  speed_degree: [0, 1, 2]
  incline_degree: [1, 2, 3, 4, 5]
  tolerance: 0.005
