# 20-element Euler-Bernoulli cantilever (aluminium strip 1 m x 50 mm x 5 mm):
#   EI = 70e9 * 0.05 * 0.005^3 / 12 = 36.46 N m^2, rho A = 2700 * 0.05 * 0.005 = 0.675 kg/m
#   w_1 = 1.8751^2 sqrt(EI / (rho A L^4)) = 25.84 rad/s (4.11 Hz).
# Tip force actuator, tip displacement sensor, modal model with 6 retained modes.
name: cantilever_beam_20
description: "20-element cantilever, tip actuator and tip sensor, 6-mode modal model"
structure:
  type: beam
  length_m: 1.0
  n_elements: 20
  EI_n_m2: 36.46
  rho_A_kg_m: 0.675
  left: clamped
  right: free
  mass_matrix: consistent
damping:
  type: rayleigh_ratios
  zeta: 0.01
  modes: [1, 2]
model:
  coordinates: modal
  n_modes: 6
actuators:
  - {name: tip_force, x_m: 1.0, limit_n: 5.0}
sensors:
  - {name: tip_disp, x_m: 1.0, kind: displacement, noise_std: 1.0e-5}
disturbance:
  - {type: impulse, x_m: 0.5, amplitude_n: 20.0, start_s: 0.05, width_s: 0.005}
  - {type: noise, x_m: 0.75, std_n: 0.05}
simulation:
  rate_hz: 1000
  duration_s: 5.0
  seed: 3
controller:
  method: lqr
  n_modes: 2                  # control modes 1-2, verify on the 6 retained modes
  control_weight: 1.0e-3
estimator:
  method: kalman_bucy
  process_noise: 1.0e3
