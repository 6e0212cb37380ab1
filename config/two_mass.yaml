# Two-degree-of-freedom spring-mass chain of Meirovitch, Dynamics and Control of Structures
# (1990), Fig. 2.4: k1 joins the ground to m1, k2 joins m1 to m2. Parameters
#   m1 = 2m, m2 = m, k1 = 2k, k2 = k with m = 10 kg, k = 1000 N/m.
# Characteristic polynomial det(K - w^2 M) = m1 m2 w^4 - (m1 k2 + m2 (k1 + k2)) w^2 + k1 k2
#   = 2 m^2 w^4 - 5 m k w^2 + 2 k^2 = 0  ->  w^2 = k / (2 m), 2 k / m  (w = 7.071, 14.142 rad/s).
name: two_mass
description: "Meirovitch Fig. 2.4 two-degree-of-freedom spring-mass chain, force at m2"
structure:
  type: chain
  masses_kg: [20.0, 10.0]          # m1 = 2m, m2 = m
  stiffnesses_n_m: [2000.0, 1000.0] # k1 = 2k, k2 = k
  fixed_left: true
damping:
  type: modal
  ratio: 0.02
model:
  coordinates: physical
actuators:
  - {name: u1, dof: 1, limit_n: 50.0}
sensors:
  - {name: q1, dof: 0, kind: displacement, noise_std: 1.0e-5}
  - {name: q2, dof: 1, kind: displacement, noise_std: 1.0e-5}
disturbance:
  type: impulse
  dof: 0
  amplitude_n: 100.0
  start_s: 0.1
  width_s: 0.01
simulation:
  rate_hz: 1000
  duration_s: 5.0
  seed: 1
controller:
  method: lqr
  control_weight: 1.0e-3
estimator:
  method: discrete_kalman
  process_noise: 1.0e3
