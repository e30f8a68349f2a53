base: nominal
name: nominal_earth
description: Nominal's scenes, seed for seed (seed_group nominal), at Earth gravity (9.807 m/s2), to show what gravity alone changes.
seed_group: nominal
physics:
  gravity_m_s2: 9.807
