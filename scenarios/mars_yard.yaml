base: nominal
name: mars_yard
description: The JPL Mars Yard, on Earth (9.807 m/s2), seen by the high NavCam rig (2.0 m mast, 0.40 m baseline) as in the paper's data set.
navcam:
  preset: high
physics:
  gravity_m_s2: 9.807
