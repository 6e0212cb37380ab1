# Double pendulum with a horizontal force F at m2 (Meirovitch Ex. 2.4/2.5), stabilized about
# its down position by LQR + Kalman-Bucy designed on the linearization, simulated on the
# NONLINEAR equations of motion (core/nonlinear.py) from an initial offset of 0.1 rad.
# The model is config/double_pendulum.yaml plus light viscous damping at both joints
# (Rayleigh dissipation F = c/2 (theta1'^2 + (theta2' - theta1')^2)): the design's full-model
# verification rejects undamped residual modes.
# Linearized about q = 0 (m1 = m2 = L1 = L2 = 1, g = 9.81): M = [[2, 1], [1, 1]],
# K = [[2 g, 0], [0, g]]  ->  w^2 = (2 -+ sqrt(2)) g  (w = 2.397, 5.787 rad/s).
name: double_pendulum_lqr
description: "Double pendulum, force F at m2, LQR + Kalman-Bucy on the linearization, nonlinear plant"
structure:
  type: lagrangian
  model_file: double_pendulum.yaml      # relative to this file
  parameters: {c: 0.02}                 # added to the file's parameters
  dissipation: "1/2*c*(theta1_dot**2 + (theta2_dot - theta1_dot)**2)"
  linearize_about: {q: [0.0, 0.0], u: [0.0]}
  input_limits_n: {F: 20.0}
sensors:
  - {name: theta1, dof: 0, kind: displacement, noise_std: 1.0e-4}
  - {name: theta2, dof: 1, kind: displacement, noise_std: 1.0e-4}
simulation:
  rate_hz: 500
  duration_s: 4.0
  seed: 3
  plant: nonlinear
  integrator: auto
  initial_q: [0.1, -0.1]
controller:
  method: lqr
  control_weight: 0.01
estimator:
  method: kalman_bucy
  process_noise: 10.0
