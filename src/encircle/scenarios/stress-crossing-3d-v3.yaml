# Stress scenario (issue 12): 4 streams of 4 hunters start 15 m north, east, south and west of the
# centre at altitudes 5, 5.7, 6.4 and 7.1 m (0.7 m apart, less than Rs)
# and cross to the opposite side (hunters 2.5 m apart in a stream), so pairs meet in 3-D above the
# centre. Speed cap 3.0 m/s. Written by scripts/make_stress_scenarios.py.
name: stress-crossing-3d-v3
description: 4 streams of 4 at altitudes 0.7 m apart cross at the centre, 3.0 m/s cap
seed: 1
duration_s: 35.0
targets:
- id: T
  trajectory:
    type: static
    position_m: [0.0, 0.0]
agents:
- id: h0
  start_m: [15.0, -3.75]
  altitude_m: 5.0
- id: h1
  start_m: [15.0, -1.25]
  altitude_m: 5.0
- id: h2
  start_m: [15.0, 1.25]
  altitude_m: 5.0
- id: h3
  start_m: [15.0, 3.75]
  altitude_m: 5.0
- id: h4
  start_m: [3.75, 15.0]
  altitude_m: 5.7
- id: h5
  start_m: [1.25, 15.0]
  altitude_m: 5.7
- id: h6
  start_m: [-1.25, 15.0]
  altitude_m: 5.7
- id: h7
  start_m: [-3.75, 15.0]
  altitude_m: 5.7
- id: h8
  start_m: [-15.0, 3.75]
  altitude_m: 6.4
- id: h9
  start_m: [-15.0, 1.25]
  altitude_m: 6.4
- id: h10
  start_m: [-15.0, -1.25]
  altitude_m: 6.4
- id: h11
  start_m: [-15.0, -3.75]
  altitude_m: 6.4
- id: h12
  start_m: [-3.75, -15.0]
  altitude_m: 7.1
- id: h13
  start_m: [-1.25, -15.0]
  altitude_m: 7.1
- id: h14
  start_m: [1.25, -15.0]
  altitude_m: 7.1
- id: h15
  start_m: [3.75, -15.0]
  altitude_m: 7.1
groups:
- id: G
  target: T
  agents: [h0, h1, h2, h3, h4, h5, h6, h7, h8, h9, h10, h11, h12, h13, h14, h15]
  topology: ring
phases:
- t_start_s: 0.0
  speed_cap_mps: 3.0
  assignment: given
  formations:
    G:
      type: offsets
      offsets_m:
      - [-15.0, -3.75]
      - [-15.0, -1.25]
      - [-15.0, 1.25]
      - [-15.0, 3.75]
      - [3.75, -15.0]
      - [1.25, -15.0]
      - [-1.25, -15.0]
      - [-3.75, -15.0]
      - [15.0, 3.75]
      - [15.0, 1.25]
      - [15.0, -1.25]
      - [15.0, -3.75]
      - [-3.75, 15.0]
      - [-1.25, 15.0]
      - [1.25, 15.0]
      - [3.75, 15.0]
      frame: world
