base: nominal
name: low_sun
description: Sun 5-15 deg above the horizon; long shadows cross the tube and the workspace.
sun:
  elevation_deg: [5, 15]
