# Two uniform links (mass m, length L each), Meirovitch Ex. 1.6 / 2.6.
# Link 1 is pinned at O and hangs at the angle theta below the horizontal; link 2 is hinged
# to it at A = (L cos, -L sin) and its other end B = (2 L cos(theta), 0) slides on the
# horizontal line through O, pushing a horizontal spring k that is undeformed at theta = 0
# (compression 2 L (1 - cos theta)).  Centres of mass: G1 = (L/2 cos, -L/2 sin),
# G2 = (3L/2 cos, -L/2 sin); both links turn at the rate |theta_dot|.
# T = link 1 about O + link 2 (translation of G2 + rotation about G2);
# V = gravity (both centres at depth L/2 sin theta) + spring.
# Expected: 2 m L^2 [theta''(1/3 + sin^2) + theta'^2 sin cos] - m g L cos + 4 k L^2 (1 - cos) sin = 0
type: lagrangian
name: two_links_spring
description: "Two hinged links, lower end sliding against a spring (Meirovitch Ex. 1.6/2.6)"
coordinates: [theta]
angles: [theta]
parameters: {m: 1.0, L: 1.0, g: 9.81, k: 20.0}
kinetic: >-
  1/2*(m*L**2/3)*theta_dot**2
  + 1/2*m*((3/2*L*sin(theta)*theta_dot)**2 + (1/2*L*cos(theta)*theta_dot)**2)
  + 1/2*(m*L**2/12)*theta_dot**2
potential: "-2*m*g*(L/2*sin(theta)) + 1/2*k*(2*L*(1 - cos(theta)))**2"
