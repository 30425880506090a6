# Case 1 (14 train / 13 test): the checkerboard of the 3 x 9 grid, i.e. the
# tasks whose speed index + incline index is even. Listed, not computed, so a
# reader sees the split. [speed m/s, incline deg]
name: case1
train:
  - [0.8, -10]
  - [0.8, -5]
  - [0.8, 0]
  - [0.8, 5]
  - [0.8, 10]
  - [1.0, -7.5]
  - [1.0, -2.5]
  - [1.0, 2.5]
  - [1.0, 7.5]
  - [1.2, -10]
  - [1.2, -5]
  - [1.2, 0]
  - [1.2, 5]
  - [1.2, 10]
