# Case 2: Case 1 plus two of its test tasks as training (docs/study.md 17): (lowest speed, second-highest
# incline) and (second speed, highest incline); on the Embry 3 x 9 grid the paper's two worst test tasks,
# (0.8 m/s, +7.5 deg) and (1.0 m/s, +10 deg): 16 train / 11 test.
name: case2
rule: checkerboard
add:          # [speed index, incline index] on the sorted grid; negative counts from the end
  - [0, -2]
  - [1, -1]
