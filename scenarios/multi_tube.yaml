base: nominal
name: multi_tube
description: Three to five tubes scattered across the workspace.
tubes:
  count: [3, 5]
  region_x_m: [1.05, 1.7]
  region_y_m: [-0.4, 0.4]
  min_separation_m: 0.18
