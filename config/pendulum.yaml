# Simple pendulum, Meirovitch Ex. 1.2: point mass m on a massless rod of length L,
# theta measured from the downward vertical.  Expected: m L^2 theta'' + m g L sin(theta) = 0.
type: lagrangian
name: pendulum
description: "Simple pendulum (Meirovitch Ex. 1.2)"
coordinates: [theta]
angles: [theta]
parameters: {m: 1.0, L: 1.0, g: 9.81}
kinetic: "1/2*m*L**2*theta_dot**2"
potential: "m*g*L*(1 - cos(theta))"
outputs: {theta: "theta"}
