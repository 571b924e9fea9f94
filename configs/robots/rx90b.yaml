# Staubli RX90B with the laser welding head (thesis 4.4.4).
# Every value is marked: [doc] documented (DESIGN.md "RX90B data", thesis), [est] engineered estimate
# with its reason. SI units unless a unit is written explicitly ("137.5 deg").
kind: robot
name: rx90b
description: Staubli RX90B six-axis arm with a 4.12 kg laser welding head, coupled J5-J6 wrist, gravity-compensation spring

kinematics:
  # [doc] modified DH (Khalil-Kleinfinger), SYMORO+ RX90 sample: D3 = RL4 = 0.450 m, spherical wrist.
  convention: modified
  alpha: ["0 deg", "90 deg", "0 deg", "-90 deg", "90 deg", "-90 deg"]
  a: [0.0, 0.0, 0.450, 0.0, 0.0, 0.0]
  # [est] r1 = 0.420 m base height ("about 0.42 m"); r6 = 0.085 m wrist centre to flange (0.085-0.100 documented range, lower end).
  d: [0.420, 0.0, 0.0, 0.450, 0.0, 0.085]
  # [est] offsets chosen so that q = 0 is the upright "candle" (arm straight up), Staubli's zero;
  # joint limits are symmetric about it.
  theta_offset: ["0 deg", "90 deg", "-90 deg", "0 deg", "0 deg", "0 deg"]

tool:
  # [est] laser focal point 0.28 m from the flange centre along a beam tilted 30 deg from the flange
  # axis towards flange -y (tool z = (0, -sin 30, cos 30): rotation +30 deg about flange x), the
  # head sitting on the flange's side as in thesis fig 1.4(b). Reason: a beam coaxial with joint 6
  # (the earlier estimate) leaves joint 4 still (q4 = 0) through the orientation-following corner,
  # where thesis C.7 has all six joints reversing and 5.5.2 has joint 4 tripping its limit.
  T_flange_tool: {xyz: [0.0, -0.14, 0.2425], rpy: ["30 deg", 0.0, 0.0]}
  payload:
    mass: 4.12                        # [doc] laser head weighed on scales (thesis 4.4.4)
    com: [0.0, 0.03, 0.11]            # [est] CAD-like: head body 0.03 m off the flange axis, 0.11 m from the flange (kept when the beam was tilted)
    inertia: {xx: 0.045, yy: 0.040, zz: 0.012}   # [est] 0.08 x 0.12 x 0.25 m box of 4.12 kg

# Link inertia priors in the link (joint) frames: mass [kg], centre of mass [m], inertia about the
# centre of mass [kg m^2]. [est] all: not public; arm about 111 kg incl. a 36 kg base; shapes from
# the link dimensions (hollow aluminium castings).
links:
  - {mass: 25.0, com: [0.0, 0.02, -0.10], inertia: {xx: 0.90, yy: 0.85, zz: 0.55}}     # shoulder column, frame on the J2 axis
  - {mass: 28.0, com: [0.20, 0.0, 0.12], inertia: {xx: 0.30, yy: 0.75, zz: 0.70}}      # upper arm along x2, lateral offset along z2
  - {mass: 12.0, com: [0.0, 0.04, 0.0], inertia: {xx: 0.16, yy: 0.10, zz: 0.15}}      # elbow housing with motor 4
  - {mass: 8.0, com: [0.0, 0.0, -0.20], inertia: {xx: 0.12, yy: 0.12, zz: 0.030}}      # forearm with motors 5, 6; frame at the wrist centre
  - {mass: 1.6, com: [0.0, -0.012, 0.0], inertia: {xx: 0.0045, yy: 0.0040, zz: 0.0035}} # wrist housing
  - {mass: 0.30, com: [0.0, 0.0, -0.015], inertia: {xx: 0.00020, yy: 0.00020, zz: 0.00030}} # flange

drive:
  # [est] gear ratios from the documented maximum joint speeds 356, 356, 296, 409, 480, 1125 deg/s
  # at a 6000 rpm motor speed (order 100, as documented).
  gear_ratio: [101.0, 101.0, 121.0, 88.0, 75.0, 32.0]
  # [est] J5-J6 coupling: motor 6 turns with q5 + q6 (thesis 3.49), hence n56 = n6.
  n56: 32.0
  # [est] rotor + gear inertias, motor side; the thesis found the factory values underestimated (4.4.2).
  motor_inertia: [3.0e-4, 3.0e-4, 1.5e-4, 6.0e-5, 6.0e-5, 3.0e-5]
  # [est] motor torque constants, motor side [N m/A], brushless servos of this size.
  motor_constant: [0.60, 0.60, 0.40, 0.25, 0.25, 0.15]
  # [est] peak currents so that n k i_max equals the maximum joint torque.
  max_current: [5.25, 2.74, 1.57, 1.55, 1.55, 2.29]
  # [est] maximum joint torques: not public; the TX90 successor lists these.
  max_joint_torque: [318.0, 166.0, 76.0, 34.0, 29.0, 11.0]

spring:
  # [est] balancing spring inside link 2, acting as a tension member from 0.10 m above the J2 axis
  # on link 1 (along z1) to 0.30 m along the upper arm; it lengthens as the arm tilts away from the
  # candle, so its force pulls the arm back. Pre-stress and stiffness balance the unloaded arm's
  # gravity torque on J2 (about 160 N m at 45 deg of tilt).
  point_link1: [0.0, 0.0, 0.10]
  point_link2: [0.30, 0.0, 0.0]
  sigma0: 1500.0        # [est] N at q = 0 (tension positive)
  stiffness: 8000.0     # [est] N/m

friction:
  # [doc] thesis Table 3.1 (normalised), times the [est] maximum joint torques above; models 1-4
  # gear (3.48), wrist a, c gear and b bearing (3.50), a scaled by T_max5, b and c by T_max6.
  models:
    "1": {kind: gear, T_aBL: 8.109, qd_s: 0.0249, delta_a: 0.5, c_v: 28.97, delta_v: 0.3338}
    "2": {kind: gear, T_aBL: 7.437, qd_s: 0.0280, delta_a: 0.5, c_v: 14.16, delta_v: 0.5214}
    "3": {kind: gear, T_aBL: 0.7068, qd_s: 0.0300, delta_a: 0.5, c_v: 1.832, delta_v: 0.4383}
    "4": {kind: gear, T_aBL: 1.1288, qd_s: 0.0250, delta_a: 0.5, c_v: 2.196, delta_v: 0.4520}
    a: {kind: gear, T_aBL: 0.3335, qd_s: 0.0750, delta_a: 0.5, c_v: 0.812, delta_v: 0.2214}
    b: {kind: bearing, T_aBL: 0.2134, qd_s: 0.3500, delta_a: 0.5, T_vl: 0.1078, qd_l: 0.900}
    c: {kind: gear, T_aBL: 0.3300, qd_s: 0.2250, delta_a: 0.5, c_v: 0.5489, delta_v: 0.3156}
  presliding:
    model: lugre
    # [est] c0 in the thesis's 1e4-1e5 range (3.8.3), per model 1, 2, 3, 4, a, b, c [N m/rad].
    stiffness: [1.0e5, 1.0e5, 5.0e4, 2.0e4, 1.0e4, 1.0e4, 1.0e4]
    damping_ratio: 0.1   # [doc] thesis (3.79)

flexibility:
  # Elastic joints for `rx90 simulate --flexible` (two-mass: rotor - spring - link). [doc] thesis
  # 5.4.1: the arm's lowest natural frequency is about 10 Hz; C.1 and 6: joint flexibility causes
  # the deviations at 300-500 mm/s. [est] which joints (2 and 3, the shoulder and elbow that carry
  # the arm), the stiffness rule (k_j ~ M_jj at the candle pose) and the 2 % damping.
  joints: [2, 3]
  frequency: "10 Hz"
  damping_ratio: 0.02

prior_uncertainty:
  # How far this arm may be from the link and rotor priors above (one standard deviation): the
  # consistent identification's Gaussian prior (rx90.config.PriorUncertainty). [est] all, from the
  # errors CAD models and data sheets are known to carry:
  main_links: 3                 # the shoulder column, upper arm and elbow castings
  main_link_mass: 0.05          # castings weighed against CAD: a few per cent
  wrist_link_mass: 0.10         # small bodies where cables, hoses and the head's mount count
  com: 0.010                    # centre of mass, per axis [m], plus com_relative of the first moment
  com_relative: 0.10
  main_link_inertia: 0.25       # identified inertias of industrial arms differ from CAD by 10-30 %
  wrist_link_inertia: 0.7       # CAD misses the wrist and the head by up to 2x
  motor_inertia: 0.3            # rotor + brake + gear input stage; factory values underestimated (thesis 4.4.2)
  payload_mass: 0.02            # the laser head, weighed on scales (thesis 4.4.4)

limits:
  q_min: ["-160 deg", "-137.5 deg", "-142.5 deg", "-270 deg", "-105 deg", "-270 deg"]   # [doc] third-party, unverified
  q_max: ["160 deg", "137.5 deg", "142.5 deg", "270 deg", "120 deg", "270 deg"]
  qd_max: ["356 deg/s", "356 deg/s", "296 deg/s", "409 deg/s", "480 deg/s", "1125 deg/s"]   # [doc] third-party
  qdd_max: [12.0, 12.0, 15.0, 25.0, 25.0, 40.0]   # [est] rad/s^2, from T_max over the arm's inertia

controller:
  # [doc] rates (thesis 2.3). [est] gains: velocity-loop bandwidth about 60 Hz from kv k_m n^2 / J,
  # position bandwidth kp about 5 Hz, below the arm's lowest ~10 Hz natural frequency.
  setpoint_rate_hz: 250
  position_rate_hz: 2000
  velocity_rate_hz: 4000
  kp: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0]
  ki: [200.0, 200.0, 200.0, 200.0, 200.0, 200.0]
  kv: [0.70, 0.80, 0.33, 0.12, 0.12, 0.15]
  tau_in: [0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005]     # [est] s
  tau_fb: [0.00025, 0.00025, 0.00025, 0.00025, 0.00025, 0.00025]
  tau_out: [0.00025, 0.00025, 0.00025, 0.00025, 0.00025, 0.00025]
  tau_ff: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001]
  k_vf: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]                          # [est] viscous compensation off
  k_af: [1.8e-3, 2.2e-3, 8.8e-4, 3.2e-4, 3.2e-4, 4.0e-4]       # [est] A s^2/rad, nominal inertia / k_m
  acceleration_feedforward: afc
  following_error_limit: [0.02, 0.02, 0.02, 0.02, 0.03, 0.05]   # [est] rad, joint side

sensors:
  resolver_counts_per_rev: 65536          # [est] 16-bit resolver interpolation
  current_lsb: [0.0013, 0.0007, 0.0004, 0.0004, 0.0004, 0.0006]    # [est] 12-bit DAC over +-i_max
  current_noise_std: [0.004, 0.003, 0.002, 0.002, 0.002, 0.002]    # [est] A

gravity: [0.0, 0.0, -9.81]
