base: nominal
name: high_mast
description: NavCams on a 2.0 m mast with a 0.40 m baseline (the JPL Mars Yard high rig).
navcam:
  preset: high
