base: nominal
name: occluded
description: A rock between the tube and the NavCams hides 20-60 % of the tube.
tubes:
  occlusion: [0.2, 0.6]
