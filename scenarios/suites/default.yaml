name: default
description: The reference case and one scenario per hard condition.
scenarios: [nominal, low_sun, dusty, occluded, multi_tube, high_mast]
