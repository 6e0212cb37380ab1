# Example evaluation study (`structctl evaluate config/study_two_mass.yaml`): the two-mass chain of
# config/two_mass.yaml (Meirovitch Fig. 2.4, one 50 N actuator on m2, Kalman filter + LQR) excited at
# its base, 2 designs x 3 records x 2 scales = 12 closed-loop runs, each scored with the benchmark
# criteria (Ohtori et al. 2004) against the uncontrolled response to the same scaled record.
# The scenario's own disturbance (an impulse) is replaced by the records.
name: study_two_mass
description: "two-mass chain, LQR control weight 1e-3 vs 1e-1, El Centro + 2 Kanai-Tajimi records"
scenario: two_mass.yaml
designs:
  - {name: lqr_r1e-3, controller: {control_weight: 1.0e-3}}   # the scenario's design
  - {name: lqr_r1e-1, controller: {control_weight: 1.0e-1}}   # 100x costlier force
records:
  - el_centro_1940                  # built-in, as recorded (PGA 0.28 g)
synthetic:                          # 2 seeded Kanai-Tajimi records, Amin-Ang envelope, scaled to 0.3 g
  model: kanai_tajimi
  n_records: 2
  seed: 2024
  duration_s: 10.0
  dt_s: 0.01
  envelope: {rise_s: 1.0, strong_s: 4.0, decay_1_s: 0.5}
  target_pga_g: 0.3
scales: [0.5, 1.0]
duration_s: 10.0                    # every run 10 s (El Centro's first 10 s hold its strong motion)
story_heights_m: 1.0                # drift = relative displacement of the springs' ends
