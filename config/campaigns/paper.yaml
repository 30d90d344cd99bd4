# The paper's three experiments (Todkar, section 5, Figures 14-16, Tables 4-6), one command:
#   airdamper campaign config/campaigns/paper.yaml --sim
# Each sweep: a label, one of zeta_a / pressure_pa / no_damper, optionally lambda, params (ROS parameter
# files, relative to this file: another tank or pipe), precision (target_rel_std or max_error) and the paper
# table it reproduces. docs/experiments.md has every key.
name: paper
description: "Todkar's air-damped quarter car: case (i) without the damper, case (ii) k 0.2 zeta_a 0.2, case (iii) k 0.4 zeta_a 0.33"
lambda: [0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.6, 1.8, 2.0]
# Every point within 0.2 % of the physical theory (95 % joint confidence per sweep), the issue's goal. At the
# estimator's default precision (delete the line) the campaign is about 6 % shorter and its largest error
# of the 51 is noise of 0.18-0.34 % (bench/results/RESULTS.md, campaign).
max_error: 2.0e-3
sweeps:
  - label: "case (i): no damper"
    no_damper: true
    paper_table: 4
  - label: "case (ii): k 0.2, zeta_a 0.2"
    zeta_a: 0.2
    params: paper_case2.yaml
    paper_table: 5
  - label: "case (iii): k 0.4, zeta_a 0.33"
    zeta_a: 0.33
    paper_table: 6
