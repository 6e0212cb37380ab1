# Double pendulum with a horizontal force F at m2, Meirovitch Ex. 2.4 / 2.5.
# Point masses m1 (at the end of rod L1) and m2 (at the end of rod L2); both angles from the
# downward vertical.  x2 = L1 sin(theta1) + L2 sin(theta2), so dW = F dx2.
type: lagrangian
name: double_pendulum
description: "Double pendulum, horizontal force F at m2 (Meirovitch Ex. 2.4/2.5)"
coordinates: [theta1, theta2]
angles: [theta1, theta2]
parameters: {m1: 1.0, m2: 1.0, L1: 1.0, L2: 1.0, g: 9.81}
inputs: [F]
kinetic: >-
  1/2*(m1 + m2)*L1**2*theta1_dot**2
  + m2*L1*L2*cos(theta2 - theta1)*theta1_dot*theta2_dot
  + 1/2*m2*L2**2*theta2_dot**2
potential: "-(m1 + m2)*g*L1*cos(theta1) - m2*g*L2*cos(theta2)"
virtual_work: "F*(L1*cos(theta1)*delta_theta1 + L2*cos(theta2)*delta_theta2)"
outputs:
  theta1: "theta1"
  theta2: "theta2"
  tip_x: "L1*sin(theta1) + L2*sin(theta2)"
