# PUMA 560, the published parameter set (Armstrong, Khatib & Burdick 1986; Corke 1996) exactly as
# Robotics Toolbox for Python's Puma560 carries it, so tests can compare with that independent
# implementation. Standard DH; link frames are the standard-DH link frames. [doc] published,
# [est] not in the published set (needed by rx90 for scaling, control and simulation).
kind: robot
name: puma560
description: Unimation PUMA 560, published dynamics (Armstrong-Khatib-Burdick / Corke), standard DH

kinematics:
  convention: standard
  alpha: ["90 deg", "0 deg", "-90 deg", "90 deg", "-90 deg", "0 deg"]   # [doc]
  a: [0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]                              # [doc]
  d: [0.67183, 0.0, 0.15005, 0.4318, 0.0, 0.0]                         # [doc] (d1 as in the Toolbox)
  theta_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

tool:
  T_flange_tool: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}

# [doc] mass, centre of mass and inertia about the centre of mass in the standard-DH link frames.
links:
  - {mass: 0.0, com: [0.0, 0.0, 0.0], inertia: {xx: 0.0, yy: 0.35, zz: 0.0, xy: 0.0, xz: 0.0, yz: 0.0}}
  - {mass: 17.4, com: [-0.3638, 0.006, 0.2275], inertia: {xx: 0.13, yy: 0.524, zz: 0.539, xy: 0.0, xz: 0.0, yz: 0.0}}
  - {mass: 4.8, com: [-0.0203, -0.0141, 0.07], inertia: {xx: 0.066, yy: 0.086, zz: 0.0125, xy: 0.0, xz: 0.0, yz: 0.0}}
  - {mass: 0.82, com: [0.0, 0.019, 0.0], inertia: {xx: 0.0018, yy: 0.0013, zz: 0.0018, xy: 0.0, xz: 0.0, yz: 0.0}}
  - {mass: 0.34, com: [0.0, 0.0, 0.0], inertia: {xx: 0.0003, yy: 0.0004, zz: 0.0003, xy: 0.0, xz: 0.0, yz: 0.0}}
  - {mass: 0.09, com: [0.0, 0.0, 0.032], inertia: {xx: 0.00015, yy: 0.00015, zz: 4e-05, xy: 0.0, xz: 0.0, yz: 0.0}}

drive:
  gear_ratio: [-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686]   # [doc]
  n56: 0.0                     # [doc] no wrist coupling in the published model
  motor_inertia: [0.0002, 0.0002, 0.0002, 3.3e-05, 3.3e-05, 3.3e-05]   # [doc] kg m^2, motor side
  motor_constant: [0.26, 0.26, 0.26, 0.09, 0.09, 0.09]   # [est] N m/A, motor side
  max_current: [6.0, 6.65, 6.4, 3.54, 3.1, 3.09]         # [est] so that |n| k i_max = max_joint_torque
  max_joint_torque: [97.6, 186.4, 89.4, 24.2, 20.1, 21.3]  # [est] Corke's peak torque estimates

friction:
  # [doc] Coulomb (both directions) and viscous friction, moved to the joint side: T_c = |G| Tc,
  # c_v = B G^2 (the Toolbox's motor-side B and Tc).
  models:
    "1": {kind: classic, coulomb: 24.7314, coulomb_neg: 27.2358, viscous: 5.80182}
    "2": {kind: classic, coulomb: 13.5847, coulomb_neg: 7.65486, viscous: 9.49687}
    "3": {kind: classic, coulomb: 7.08923, coulomb_neg: 5.63916, viscous: 3.98043}
    "4": {kind: classic, coulomb: 0.851608, coulomb_neg: 1.28502, viscous: 0.411645}
    "5": {kind: classic, coulomb: 0.666007, coulomb_neg: 1.04288, viscous: 0.427283}
    "6": {kind: classic, coulomb: 0.303677, coulomb_neg: 0.805203, viscous: 0.215823}
  presliding:
    model: lugre
    stiffness: [2.0e4, 2.0e4, 2.0e4, 5.0e3, 5.0e3, 5.0e3]   # [est]
    damping_ratio: 0.1

limits:
  q_min: [-2.79253, -0.785398, -3.92699, -1.91986, -1.74533, -4.64258]   # [doc] Toolbox qlim, rad
  q_max: [2.79253, 3.92699, 0.785398, 2.96706, 1.74533, 4.64258]
  qd_max: [8.0, 10.0, 10.0, 5.0, 5.0, 5.0]        # [est] rad/s
  qdd_max: [15.0, 15.0, 15.0, 30.0, 30.0, 30.0]   # [est] rad/s^2

controller:
  # [est] all: the published set has no controller; a cascade tuned like the RX90B's.
  kp: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0]
  ki: [200.0, 200.0, 200.0, 200.0, 200.0, 200.0]
  kv: [1.0, 1.5, 0.8, 0.2, 0.2, 0.2]
  tau_in: [0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005]
  tau_fb: [0.00025, 0.00025, 0.00025, 0.00025, 0.00025, 0.00025]
  tau_out: [0.00025, 0.00025, 0.00025, 0.00025, 0.00025, 0.00025]
  tau_ff: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001]
  k_vf: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  k_af: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  acceleration_feedforward: afc
  following_error_limit: [0.03, 0.03, 0.03, 0.05, 0.05, 0.05]

sensors:
  resolver_counts_per_rev: 4000     # [est] incremental encoders of the era
  current_lsb: [0.003, 0.003, 0.003, 0.0017, 0.0015, 0.0015]
  current_noise_std: [0.005, 0.005, 0.005, 0.003, 0.003, 0.003]

gravity: [0.0, 0.0, -9.81]
