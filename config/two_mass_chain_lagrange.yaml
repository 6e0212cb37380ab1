# Two-degree-of-freedom spring-mass chain, Meirovitch Ex. 2.7 (Hamilton's equations):
# wall -k1- m1 -k2- m2, displacements q1, q2, external forces Q1, Q2 on the masses.
# Expected: q_i' = p_i/m_i, p1' = -(k1+k2) q1 + k2 q2 + Q1, p2' = k2 q1 - k2 q2 + Q2.
type: lagrangian
name: two_mass_chain
description: "Two-mass spring chain (Meirovitch Ex. 2.7)"
coordinates: [q1, q2]
parameters: {m1: 1.0, m2: 0.5, k1: 100.0, k2: 50.0}
inputs: [Q1, Q2]
kinetic: "1/2*m1*q1_dot**2 + 1/2*m2*q2_dot**2"
potential: "1/2*k1*q1**2 + 1/2*k2*(q2 - q1)**2"
generalized_forces: {q1: "Q1", q2: "Q2"}
