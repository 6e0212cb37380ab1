# Default demo scenario (`make demo`): 10-story shear building under the 1940 El Centro
# N-S record, three active tendons/actuators on the lower floors, noisy displacement and
# velocity sensors, Kalman-Bucy estimator + LQR.
#   m = 3.6e5 kg per floor, k = 6.5e8 N/m per story
#   -> w_1 = 2 sqrt(k/m) sin(pi / 42) = 6.35 rad/s (1.01 Hz), 2 % modal damping.
name: ten_story_el_centro
description: "10-story shear building, El Centro 1940 N-S, 3 actuators, Kalman-Bucy + LQR"
structure:
  type: shear_building
  floors: 10
  mass_kg: 3.6e5
  stiffness_n_m: 6.5e8
damping:
  type: modal
  ratio: 0.02
model:
  coordinates: physical
actuators:
  - {name: act1, dof: 0, limit_n: 2.0e6}
  - {name: act2, dof: 1, limit_n: 2.0e6}
  - {name: act3, dof: 2, limit_n: 2.0e6}
sensors:
  - {name: d1, dof: 0, kind: displacement, noise_std: 1.0e-4}
  - {name: d5, dof: 4, kind: displacement, noise_std: 1.0e-4}
  - {name: d10, dof: 9, kind: displacement, noise_std: 1.0e-4}
  - {name: v10, dof: 9, kind: velocity, noise_std: 1.0e-3}
disturbance:
  type: ground_motion
  record: el_centro_1940
  scale: 1.0
  start_s: 0.0
simulation:
  # 200 Hz: > 15 samples per period of the highest (10th) mode, and what the separate-process
  # chain holds in real time on a 2-core machine (bench/ P1/P2 give the 1-2 kHz figures).
  rate_hz: 200
  duration_s: 30.0
  seed: 7
controller:
  method: lqr
  control_weight: 1.0e-8      # R (1/N^2) against Q = twice the modal energy
estimator:
  method: kalman_bucy
  process_noise: 1.0e7        # modal force intensity; measurement noise from sensors[].noise_std
