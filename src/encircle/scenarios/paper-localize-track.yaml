# The paper's localization-and-tracking experiment (Section 4.3, Table 3, Figs. 5-7; docs/design.md §4):
# 3 reconnaissance quadrotors at 14 m, 16 m and 5 m each locate one moving vehicle (camera tilted 45°
# down, 640x480, 70° horizontal FOV) and the filtered estimate is what 7 hunters in 3 groups track,
# flying an arc behind their vehicle.
# Chosen here (the paper is silent): vehicle paths (three cars, ~0.6 m/s north in lanes 15 m apart with a
# seeded smooth wander), the reconnaissance path (follow: stand off behind the estimate along the fixed
# yaw so the vehicle stays in the middle of the image), hunters at 8 m altitude (3 m above the 5 m
# reconnaissance quadrotor, so they never share its height), arc behind of radius 4 m over 120°, group
# sizes 3 + 2 + 2, gains designed for eta = 2 (was 1 until 2026-12-15: the hunters lagged the slots that
# turn with the estimated heading; docs/design.md §7). The localization noise profile is the issue's default:
# pixel sigma 2 px, attitude sigma 0.3°/axis/frame, position sigma 2 cm horizontal / 3 cm vertical,
# height error sigma 5 cm, 20 Hz detections with 5 % missed.
# Target filter: constant velocity with white acceleration 0.003 m²/s³ (was 0.05 until 2026-12-15):
# the cars' wander accelerates them by ~0.03 m/s² over 15-60 s, and the heading the arcs turn by
# comes from the estimated velocity, so a quieter velocity is worth more than its ~1.2 s lag
# (docs/design.md §7).
name: paper-localize-track
description: 3 recon (14, 16, 5 m) locate 3 moving cars; 7 hunters in 3 groups track behind them
seed: 3
duration_s: 60.0
vehicle:
  model: rigid_body
avoidance: {method: hooke, form: paper, Rc_m: 2.2, Rs_m: 1.3, alpha: 10.0, beta: 2.0}
control:
  gains: {eta: 2.0}
noise:
  position_sigma_m: [0.02, 0.03]
  velocity_sigma_mps: 0.02
perception:
  detector: camera_model
  profile:
    camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: 45.0}
    detection: {pixel_sigma_px: 2.0, miss_probability: 0.05, false_alarm_rate: 0.0, rate_hz: 20.0}
    pose:
      attitude_sigma_deg: [0.3, 0.3, 0.3]
      position_sigma_h_m: 0.02
      position_sigma_v_m: 0.03
      height_sigma_m: 0.05
  filter: {model: cv, accel_psd: 0.003}
  frames_to_save: 4
targets:
  - id: V1
    size_m: [4.5, 1.8, 1.5]
    trajectory: {type: smooth_random, start_m: [0.0, 0.0], mean_velocity_mps: [0.6, 0.0], wander_speed_mps: 0.25, seed: 21}
  - id: V2
    size_m: [4.5, 1.8, 1.5]
    trajectory: {type: smooth_random, start_m: [0.0, 15.0], mean_velocity_mps: [0.6, 0.0], wander_speed_mps: 0.25, seed: 22}
  - id: V3
    size_m: [4.5, 1.8, 1.5]
    trajectory: {type: smooth_random, start_m: [0.0, 30.0], mean_velocity_mps: [0.6, 0.0], wander_speed_mps: 0.25, seed: 23}
agents:
  - {id: r1, role: recon, start_m: [-13.25, 0.0], altitude_m: 14.0, path: {type: follow, target: V1}}
  - {id: r2, role: recon, start_m: [-15.25, 15.0], altitude_m: 16.0, path: {type: follow, target: V2}}
  - {id: r3, role: recon, start_m: [-4.25, 30.0], altitude_m: 5.0, path: {type: follow, target: V3}}
  - {id: h1, start_m: [-8.0, -3.0], altitude_m: 8.0}
  - {id: h2, start_m: [-8.0, 0.0], altitude_m: 8.0}
  - {id: h3, start_m: [-8.0, 3.0], altitude_m: 8.0}
  - {id: h4, start_m: [-8.0, 13.0], altitude_m: 8.0}
  - {id: h5, start_m: [-8.0, 17.0], altitude_m: 8.0}
  - {id: h6, start_m: [-8.0, 28.0], altitude_m: 8.0}
  - {id: h7, start_m: [-8.0, 32.0], altitude_m: 8.0}
groups:
  - {id: G1, target: V1, agents: [h1, h2, h3], topology: ring, pinning: all}
  - {id: G2, target: V2, agents: [h4, h5], topology: ring, pinning: all}
  - {id: G3, target: V3, agents: [h6, h7], topology: ring, pinning: all}
phases:
  - t_start_s: 0.0
    speed_cap_mps: 3.0
    assignment: optimal
    formations:
      G1: {type: arc_behind, radius_m: 4.0, span_deg: 120.0}
      G2: {type: arc_behind, radius_m: 4.0, span_deg: 120.0}
      G3: {type: arc_behind, radius_m: 4.0, span_deg: 120.0}
metrics:
  encirclement_threshold_m: 0.5
