basis:
  fourier_order: 10
  speed_degree: 1
  incline_degree: 3
cv:
  case: 1
  fourier_order: [4, 6, 8, 10, 12, 15]
  speed_degree: [0, 1, 2]
  incline_degree: [1, 2, 3, 4, 5]
