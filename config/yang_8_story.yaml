# Eight-story shear building of Yang et al. (J. N. Yang, A. Akbarpour, P. Ghaemmaghami,
# "New optimal control algorithms for structural control", J. Eng. Mech. 113(9), 1987):
# every floor m = 345.6 t, k = 3.404e5 kN/m, c = 2937 kN s/m.  In SI:
#   m = 345.6e3 kg, k = 3.404e8 N/m, c = 2.937e6 N s/m.
# Active tendon/actuator at the first floor, El Centro scaled to 0.25 g.
name: yang_8_story
description: "Yang et al. 8-story shear building, El Centro scaled to PGA 0.25 g"
structure:
  type: shear_building
  floors: 8
  mass_kg: 345.6e3
  stiffness_n_m: 3.404e8
  damping_n_s_m: 2.937e6
damping:
  type: explicit
actuators:
  - {name: act1, dof: 0, limit_n: 1.0e6}
sensors:
  - {name: d1, dof: 0, kind: displacement, noise_std: 1.0e-4}
  - {name: d8, dof: 7, kind: displacement, noise_std: 1.0e-4}
  - {name: a8, dof: 7, kind: acceleration, absolute: true, noise_std: 0.05}
disturbance:
  type: ground_motion
  record: el_centro_1940
  pga_m_s2: 2.4517        # 0.25 g
simulation:
  rate_hz: 1000
  duration_s: 30.0
  seed: 11
controller:
  method: lqr
  n_modes: 4                  # control the 4 lowest modes, verify on all 8
  control_weight: 1.0e-8
estimator:
  method: kalman_bucy
  process_noise: 1.0e7
