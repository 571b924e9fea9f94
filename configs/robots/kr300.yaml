# KUKA KR 300 R2500 ultra (KR QUANTEC) with a 200 kg payload, as measured by TU Kaiserslautern
# (Weigand, Ulmen, Janot, Ruskowski, IROS 2021; data/kuka_kr300/, MIT). Every value is marked:
# [doc] transcribed from the authors' files (repository JonasWeigand/Robot_Identification, commit
# 9e403c07: "model file" = model_KUKA_Quantec_Ultra_KR300.m, "counterbalance file" =
# hydraulic_weight_counterbalance.m, "para" = the `para` struct inside run_A.mat / run_B.mat), or
# [est] an engineered estimate with its reason. SI units unless a unit is written explicitly.
#
# Joint angles here are the model's (KUKA's axis angles A1..A6). The logs count from the
# controller's zero, the KUKA home pose: q = q_log + [0, -90, 90, 0, 0, 0] deg (the authors' `qs`);
# import them with `rx90 import --joint-offsets 0,-90deg,90deg,0,0,0`.
kind: robot
name: kr300
description: KUKA KR 300 R2500 ultra (Quantec), 200 kg payload, hydropneumatic counterbalance on axis 2

kinematics:
  # [doc] model file: standard DH (Robotics Toolbox: Rz(q + offset) Tz(d) Tx(a) Rx(alpha)).
  convention: standard
  alpha: ["90 deg", "0 deg", "-90 deg", "90 deg", "-90 deg", "180 deg"]
  a: [0.350, 1.150, 0.041, 0.0, 0.0, 0.0]
  d: [-0.675, -0.189, 0.189, -1.000, 0.0, -0.240]
  # [doc] model file `offset` (the DH zero of joint 3 is 90 deg off KUKA's A3 = 0); the
  # controller-zero offsets of the logs are not a DH offset, see the header.
  theta_offset: ["0 deg", "0 deg", "90 deg", "0 deg", "0 deg", "0 deg"]
  # [doc] model file: base trotx(180 deg), the ceiling-style DH base frame (z down) of KUKA's convention.
  base: {xyz: [0.0, 0.0, 0.0], rpy: ["180 deg", 0.0, 0.0]}

tool:
  # [doc] model file: tool troty(-90 deg), tool z along the flange normal's perpendicular (KUKA's flange frame).
  T_flange_tool: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, "-90 deg", 0.0]}
  # [doc] model file: 200 kg at 100 mm along the link-6 (flange) z axis. The authors lump it into link 6
  # together with the 17.78 kg axis-6 body; it is kept here as the payload (rx90 adds it to link 6's
  # parameters, so the dynamics and the identified link-6 parameters are the same as lumped), so that
  # the payload can be changed or removed without touching the arm's CAD values.
  # [doc] a point mass, as the authors model it; the load's own inertia is not published.
  payload:
    mass: 200.0
    com: [0.0, 0.0, 0.100]
    inertia: {xx: 0.0, yy: 0.0, zz: 0.0}

# [doc] model file (CAD values): mass [kg], centre of mass `r` [m] and inertia about the centre of mass
# in the standard-DH link frames. The file's order is I = [Lxx Lyy Lzz Lxy Lyz Lxz]; the Toolbox
# builds the matrix [Lxx Lxy Lxz; Lxy Lyy Lyz; Lxz Lyz Lzz] from it, i.e. the products are inertia-matrix
# elements (J_xy = -int xy dm), rx90's convention, and are copied with their signs (xy = Lxy, yz = Lyz,
# xz = Lxz).
links:
  - {mass: 395.40, com: [-0.353, 0.174, -0.004], inertia: {xx: 16.733765, yy: 29.799119, zz: 32.814954, xy: -1.703664, yz: 0.129384, xz: 4.404062}}
  - {mass: 339.12, com: [-0.709, -0.001, 0.023], inertia: {xx: 7.507819, yy: 88.886691, zz: 88.673761, xy: 0.430046, yz: 0.173157, xz: -4.396607}}
  - {mass: 105.21, com: [-0.018, -0.018, -0.076], inertia: {xx: 10.783798, yy: 10.186135, zz: 1.943179, xy: 0.118474, yz: -0.606384, xz: -0.101950}}
  - {mass: 35.80, com: [0.0, 0.236, 0.001], inertia: {xx: 0.425035, yy: 0.217993, zz: 0.428465, xy: -4.0e-6, yz: -0.011353, xz: -2.7e-5}}
  - {mass: 31.46, com: [0.0, -0.080, -0.009], inertia: {xx: 0.283826, yy: 0.229562, zz: 0.258266, xy: -4.0e-6, yz: -0.019521, xz: -1.20e-4}}
  # [doc] the axis-6 body of the model file's lumped link 6 (17.78 kg at -50 mm; no inertia given there).
  - {mass: 17.78, com: [0.0, 0.0, -0.050], inertia: {xx: 0.0, yy: 0.0, zz: 0.0}}

drive:
  # [doc] para.u (= the model file's G: 1798/7, 1872/7, 757/3, 221, 5032/21, 206793/1340).
  gear_ratio: [256.857143, 267.428571, 252.333333, 221.0, 239.619048, 154.323134]
  n56: 0.0                     # [doc] the authors' model has no wrist coupling
  # [doc] model file `Jm`, motor side (the Toolbox adds G^2 Jm at the joint). para.J_mr has the same
  # values on axes 1-3 but 0.01 on 4-6; the model file's 0.00173 is taken, since the authors' own
  # model inertias (m_all in the .mat: 85.3, 117.0, 41.3 kg m^2 on axes 4-6) carry G^2 x 0.00173.
  motor_inertia: [0.00923, 0.0118, 0.0118, 0.00173, 0.00173, 0.00173]
  motor_constant: [1.81, 1.89, 1.89, 1.41, 1.41, 1.41]     # [doc] para.k_T [N m/A], motor side
  # [est] 50 N m motor side (para.torque_amp_limit, the authors' drive torque limit) / k_T.
  max_current: [27.62, 26.46, 26.46, 35.46, 35.46, 35.46]
  # [est] u x 50 N m (para.torque_amp_limit); KUKA publishes no motor torque limits. The logs reach
  # about 20 N m motor side.
  max_joint_torque: [12842.9, 13371.4, 12616.7, 11050.0, 11981.0, 7716.2]
  # The limits above are one estimate (50 N m) for motors of two sizes (rotor inertias 0.0118 and
  # 0.00173 kg m^2), not the axes' torque ranges: the logs' rms torques differ 13x between axes 2
  # and 4 where these differ 1.2x. Identification balances the joints by the measured torques
  # instead (thesis 4.67; by T_max, 4.68, it left joint 4's friction at its prior).
  identification_row_scaling: measured

spring:
  # [doc] counterbalance file: a Bucher Hydraulics hydropneumatic cylinder between link 1 and link 2.
  kind: gas
  anchor_distance_link1: 0.8      # [doc] D, anchor on link 1 to axis 2 (CAD)
  anchor_distance_link2: 0.2      # [doc] k, anchor on link 2 to axis 2 (CAD)
  # [doc] the cylinder is shortest (fully retracted) at A2 = -95 deg, 5 deg behind the vertical upper arm.
  q2_shortest: "-95 deg"
  piston_diameter: 0.055          # [doc] (the authors' own approximation from Bucher's site and DIN EN 22553)
  rod_diameter: 0.030             # [doc]
  gas_mass: 0.159                 # [doc] nitrogen, 2 x 0.0795 kg
  gas_volume: 0.00096             # [doc] 2 x 0.48 l, the gas volume at the shortest length
  temperature: 328.0              # [doc] K, the robot's maximum operating temperature, as the authors take it
  specific_gas_constant: 296.8    # [doc] nitrogen, J/(kg K)
  compressibility: 1.01           # [doc] nitrogen's Z at 176 bar, 295.5 K (the file gives 1.02986 at 328 K)
  polytropic_exponent: 1.0        # [doc] the authors' law is isothermal (p V = Z m R T)
  scale: 1.0                      # prior of the identified k_gas_scale

friction:
  # Tribological gear models, thesis (3.48), fitted (relative least squares, 0.005-0.8 rad/s) to the
  # authors' identified joint-side curves f_coul tanh(s qd) + f_a tanh(f_b qd) + f_vis qd (para; s = 10,
  # their feed-forward's para.s_f_ff); the fits are within 5 % of those curves. [est] delta_a = 0.5 and
  # qd_s = 2 rad/s (the bound) where the curve has no decaying asperity part. Not carried: their
  # constant f_asym (54, -256, -201, -2.1, 0.49, 0.37 N m), which a gear model cannot hold.
  models:
    "1": {kind: gear, T_aBL: 195.90, qd_s: 0.0014, delta_a: 0.5, c_v: 2210.1, delta_v: 0.3367}
    "2": {kind: gear, T_aBL: 240.77, qd_s: 2.0, delta_a: 0.5, c_v: 2386.3, delta_v: 0.0663}
    "3": {kind: gear, T_aBL: 272.38, qd_s: 2.0, delta_a: 0.5, c_v: 2124.2, delta_v: 0.1053}
    "4": {kind: gear, T_aBL: 17.541, qd_s: 0.0209, delta_a: 0.5, c_v: 465.16, delta_v: 0.2582}
    "5": {kind: gear, T_aBL: 37.411, qd_s: 2.0, delta_a: 0.5, c_v: 1010.35, delta_v: 0.0530}
    "6": {kind: gear, T_aBL: 61.423, qd_s: 2.0, delta_a: 0.5, c_v: 484.93, delta_v: 0.1499}
  presliding:
    model: lugre
    # [est] c0 so that the asperity level is reached within about 2e-5 rad, the order of the authors'
    # backlash para.q_back = 3e-5 rad; per model 1..6 [N m/rad].
    stiffness: [1.0e7, 1.0e7, 1.0e7, 1.0e6, 1.0e6, 3.0e6]
    damping_ratio: 0.1   # [doc] thesis (3.79)

limits:
  # [doc] model file qlim (KUKA's axis ranges in model angles).
  q_min: ["-147 deg", "-140 deg", "-112 deg", "-350 deg", "-122.5 deg", "-350 deg"]
  q_max: ["147 deg", "-5 deg", "153 deg", "350 deg", "122.5 deg", "350 deg"]
  # [est] KUKA's data-sheet axis speeds for the KR 300 R2500 ultra as recalled (not in the authors' files,
  # unverified); the logs stay below 45 deg/s.
  qd_max: ["105 deg/s", "107 deg/s", "114 deg/s", "179 deg/s", "172 deg/s", "219 deg/s"]
  qdd_max: [3.0, 3.0, 3.0, 6.0, 6.0, 8.0]   # [est] rad/s^2, a heavy arm; the logged references stay below 1.1

controller:
  # [doc] para: cascade of a P position loop K_pos = 10 1/s (velocity command per joint-side position
  # error, reference velocity fed forward) and a P velocity loop K_vel = 20 20 20 1.8 1.8 1.8 N m of
  # motor torque per rad/s of joint-side velocity error, at the logs' 250 Hz (4 ms). rx90's loop is
  # on the motor side: kp = K_pos, ki = 0 (no integral action published), kv = K_vel / (k_T u)
  # [A s/rad per motor rad/s]. (K_vel in joint-side units is what reproduces the logged following
  # errors: about 0.3 deg on axes 1-3, several degrees on the wrist.)
  setpoint_rate_hz: 250     # [doc]
  position_rate_hz: 250     # [doc] the authors' cascade runs at the 4 ms rate
  velocity_rate_hz: 2000    # [est] a finer plant/velocity step for simulation; the loop gain is that low
  kp: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  ki: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  kv: [0.043019, 0.039569, 0.041938, 0.0057767, 0.0053275, 0.0082724]
  tau_in: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]     # [est] the authors' model has no filters
  tau_fb: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  tau_out: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  tau_ff: [0.004, 0.004, 0.004, 0.004, 0.004, 0.004]   # [est] one set-point period
  k_vf: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]                  # [est] viscous compensation off
  # [est] A s^2/rad: rotor plus a rough link inertia at the home pose (1000, 2000, 1000, 50, 50, 5 kg m^2
  # joint side) over k_T u^2; the authors feed forward their whole model torque instead.
  k_af: [0.01347, 0.02104, 0.01455, 0.00195, 0.00184, 0.00138]
  acceleration_feedforward: afc
  # [est] rad, joint side: several times the logged errors (0.4 deg on 1-3, 8 deg on the wrist).
  following_error_limit: [0.05, 0.05, 0.05, 0.25, 0.25, 0.25]

sensors:
  resolver_counts_per_rev: 65536        # [est] 16-bit resolver interpolation
  current_lsb: [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]        # [est] A; the logs give torque to 1e-4 N m (para.torque_resolution = 4 digits)
  current_noise_std: [0.02, 0.02, 0.02, 0.02, 0.02, 0.02]  # [est] A

gravity: [0.0, 0.0, -9.81]
