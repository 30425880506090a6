# Case 1: the checkerboard of the task grid (docs/study.md 3 and 17): a task trains when its speed index +
# incline index is even, every other grid task tests. The grid is the data's (data/grid.json of an output
# folder lists both splits); on the Embry 3 x 9 grid: 14 train / 13 test.
name: case1
rule: checkerboard
