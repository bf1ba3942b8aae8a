# Stress scenario (issue 12): 8 hunters on a circle of radius 6.00 m (about 3 m apart), each sent to
# the antipodal slot with the given assignment, so every path runs through the centre at once.
# Speed cap 3.0 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-antipodal-8-v3
description: 8 hunters on a circle of 6.0 m, each to the antipodal slot, 3.0 m/s cap
seed: 1
duration_s: 26.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [6.0, 0.0]
  altitude_m: 5.0
- id: h1
  start_m: [4.243, 4.243]
  altitude_m: 5.0
- id: h2
  start_m: [0.0, 6.0]
  altitude_m: 5.0
- id: h3
  start_m: [-4.243, 4.243]
  altitude_m: 5.0
- id: h4
  start_m: [-6.0, 0.0]
  altitude_m: 5.0
- id: h5
  start_m: [-4.243, -4.243]
  altitude_m: 5.0
- id: h6
  start_m: [-0.0, -6.0]
  altitude_m: 5.0
- id: h7
  start_m: [4.243, -4.243]
  altitude_m: 5.0
groups:
- id: G
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 3.0
  assignment: given
  formations:
    G:
      type: offsets
      offsets_m:
      - [-6.0, -0.0]
      - [-4.243, -4.243]
      - [-0.0, -6.0]
      - [4.243, -4.243]
      - [6.0, -0.0]
      - [4.243, 4.243]
      - [0.0, 6.0]
      - [-4.243, 4.243]
      frame: world
