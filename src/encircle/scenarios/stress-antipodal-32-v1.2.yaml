# Stress scenario (issue 12): 32 hunters on a circle of radius 15.28 m (about 3 m apart), each sent to
# the antipodal slot with the given assignment, so every path runs through the centre at once.
# Speed cap 1.2 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-antipodal-32-v1.2
description: 32 hunters on a circle of 15.3 m, each to the antipodal slot, 1.2 m/s cap
seed: 1
duration_s: 59.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [15.279, 0.0]
  altitude_m: 5.0
- id: h1
  start_m: [14.985, 2.981]
  altitude_m: 5.0
- id: h2
  start_m: [14.116, 5.847]
  altitude_m: 5.0
- id: h3
  start_m: [12.704, 8.488]
  altitude_m: 5.0
- id: h4
  start_m: [10.804, 10.804]
  altitude_m: 5.0
- id: h5
  start_m: [8.488, 12.704]
  altitude_m: 5.0
- id: h6
  start_m: [5.847, 14.116]
  altitude_m: 5.0
- id: h7
  start_m: [2.981, 14.985]
  altitude_m: 5.0
- id: h8
  start_m: [0.0, 15.279]
  altitude_m: 5.0
- id: h9
  start_m: [-2.981, 14.985]
  altitude_m: 5.0
- id: h10
  start_m: [-5.847, 14.116]
  altitude_m: 5.0
- id: h11
  start_m: [-8.488, 12.704]
  altitude_m: 5.0
- id: h12
  start_m: [-10.804, 10.804]
  altitude_m: 5.0
- id: h13
  start_m: [-12.704, 8.488]
  altitude_m: 5.0
- id: h14
  start_m: [-14.116, 5.847]
  altitude_m: 5.0
- id: h15
  start_m: [-14.985, 2.981]
  altitude_m: 5.0
- id: h16
  start_m: [-15.279, 0.0]
  altitude_m: 5.0
- id: h17
  start_m: [-14.985, -2.981]
  altitude_m: 5.0
- id: h18
  start_m: [-14.116, -5.847]
  altitude_m: 5.0
- id: h19
  start_m: [-12.704, -8.488]
  altitude_m: 5.0
- id: h20
  start_m: [-10.804, -10.804]
  altitude_m: 5.0
- id: h21
  start_m: [-8.488, -12.704]
  altitude_m: 5.0
- id: h22
  start_m: [-5.847, -14.116]
  altitude_m: 5.0
- id: h23
  start_m: [-2.981, -14.985]
  altitude_m: 5.0
- id: h24
  start_m: [-0.0, -15.279]
  altitude_m: 5.0
- id: h25
  start_m: [2.981, -14.985]
  altitude_m: 5.0
- id: h26
  start_m: [5.847, -14.116]
  altitude_m: 5.0
- id: h27
  start_m: [8.488, -12.704]
  altitude_m: 5.0
- id: h28
  start_m: [10.804, -10.804]
  altitude_m: 5.0
- id: h29
  start_m: [12.704, -8.488]
  altitude_m: 5.0
- id: h30
  start_m: [14.116, -5.847]
  altitude_m: 5.0
- id: h31
  start_m: [14.985, -2.981]
  altitude_m: 5.0
groups:
- id: G
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7, h8, h9, h10, h11, h12, h13, h14, h15, h16, h17, h18, h19, h20, h21, h22, h23, h24, h25, h26,
    h27, h28, h29, h30, h31]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 1.2
  assignment: given
  formations:
    G:
      type: offsets
      offsets_m:
      - [-15.279, -0.0]
      - [-14.985, -2.981]
      - [-14.116, -5.847]
      - [-12.704, -8.488]
      - [-10.804, -10.804]
      - [-8.488, -12.704]
      - [-5.847, -14.116]
      - [-2.981, -14.985]
      - [-0.0, -15.279]
      - [2.981, -14.985]
      - [5.847, -14.116]
      - [8.488, -12.704]
      - [10.804, -10.804]
      - [12.704, -8.488]
      - [14.116, -5.847]
      - [14.985, -2.981]
      - [15.279, -0.0]
      - [14.985, 2.981]
      - [14.116, 5.847]
      - [12.704, 8.488]
      - [10.804, 10.804]
      - [8.488, 12.704]
      - [5.847, 14.116]
      - [2.981, 14.985]
      - [0.0, 15.279]
      - [-2.981, 14.985]
      - [-5.847, 14.116]
      - [-8.488, 12.704]
      - [-10.804, 10.804]
      - [-12.704, 8.488]
      - [-14.116, 5.847]
      - [-14.985, 2.981]
      frame: world
