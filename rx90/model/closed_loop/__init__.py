"""Closed-loop simulation of the robot: controller, drives, friction, spring and arm (thesis 2.2, 5.2).

The closed-loop model of thesis figs 2.3 and 5.1 is a set of blocks with named signals (the
controller's in :mod:`rx90.model.controller.cascade`, the plant's here) wired in one place,
:func:`build_closed_loop`, and run by :func:`simulate` with a fixed-step integrator locked to the
4 kHz velocity loop.

Plant (thesis 2.4, 3.8, 4.12-4.13), joint side, SI units::

    M^N(q) qdd + c(q, qd) + g(q) + (de_c/dq)^T sigma(q) + T^(f) = T^(m) + T^(x),
    M^N = M(q) + T^T J^(m) T,     T^(m) = T^T K^(m) i^(m)      (2.5, 2.6)

with the friction T^(f) = C^T T_model(w, z) of the friction models (RX90B: 1-4, a, b, c on the
model velocities w = C qd, q̇7 = q̇5 + q̇6, thesis 3.49-3.52), each with pre-sliding: LuGre
(3.70, bristle state z per model, c1 from the damping ratio (3.79) and the model's effective
inertia 1 / (c_k M^N(q0)^-1 c_k^T)), arctan (3.69), switching (3.68) or off. T^(x) is the hook
for extra torques (the virtual robot's hidden effects); a hook may also ``bind`` to the wired
loop to read signals (e.g. the motor currents) and to change slowly varying plant parameters
between steps (e.g. a viscosity that follows a thermal state), see :class:`ExtraTorque`.

Optional elastic transmissions (``joint_stiffness``, ``joint_damping``: per transmission, e.g.
those ``rx90 fit-flexibility`` finds on joints 1-4; coupled joints, the RX90B wrist 5-6, elastic
as a pair): a two-mass model, the rotors (the elastic block J_R of T^T J^(m) T, a 2x2 block on
the wrist) carrying the motor torque and the friction, spring-dampers on the deflections
delta = A (theta - q), A = diag(T)^-1 T (the plant's tendons), to the links, which get A^T s
(:func:`transmission_block`); the resolver and the friction see the rotors. Integrated by the
same ROS2 stages, the rotors' W (a small symmetric solve; a division on an uncoupled joint)
including the friction slope and the transmissions' own A^T (D + h K) A.

Integration scheme (one step h = 250 µs per velocity-loop tick, optionally ``substeps``):

* the current is held over the step (the DSP's zero-order hold), so T^(m) is constant in it;
* arm velocities: ROS2, the two-stage L-stable Rosenbrock-W method (Verwer et al. 1999,
  gamma = 1 + 1/sqrt(2)) with W = M^N(q0) + gamma h C^T diag(dT_model/dw) C. Second order for
  any W; putting the friction's velocity derivative in W makes the stiff parts (the arctan
  transition's 1e6-scale slope, the infinite slope of c_v |w|^(1-delta_v) at w = 0, the LuGre
  damping c1) linearly implicit, so they neither chatter nor limit the step. With that
  derivative zero, ROS2 is Heun's method.
* arm positions: q1 = q0 + h qd0 + h²/2 k1 (the W-method's position stage, second order);
* LuGre states: (3.70a) is, along the model coordinate, a linear relaxation towards the moving
  target z_ss = sign g(w) / c0 with rate c0 / g per radian. It is solved by exponential time
  differencing over the step's own displacement Delta = C (q1 - q0) (the stage point uses
  h C qd0), with the target linear between its values at the two stage velocities
  (:func:`_lugre_state`): exact for constant g, stable for any stiffness c0 |w| h / g (about
  10 at 0.2 rad/s on joint 1, 1e6 at 4 rad/s, where the Stribeck level g has decayed), and — unlike an exponential step towards a frozen target — it keeps
  the bristle rate dz/dt = w - c0 |w| z / g, which the damping c1 multiplies, at its true small
  value in sliding; a frozen target leaves an O(h) error there that made the scheme first order.
  The pre-sliding deflection follows the arm's own displacement, so c0 z is a consistent spring.
* Masing pre-sliding (``presliding="masing"``): the same relaxation on the outer curve; after a
  reversal the branch is the outer curve scaled by two about the reversal point, exact per piece,
  the step split where a branch closes its loop (:func:`_masing_relax`). The state column keeps
  the reversal points (rows ``FZ_*``).
* Pinocchio calls per step: crba (M at q0) and rnea(q0, qd0, 0) (= c + g, cheaper than
  nonLinearEffects) for stage 1, one rnea at the stage point for stage 2: u = T - rnea(q*, qd*, k1) - T^T J^(m) T k1 is the
  exact residual M^N(q*) (f* - k1), and W k2 = u - M^N(q0) k1 replaces M^N(q*) by M^N(q0) in
  that O(h) residual only, which keeps second order. The 6x6 Cholesky factorisations (M^N for
  the recorded acceleration, W for the stages) and all controller, friction and spring
  arithmetic run in numba kernels (``cache=True``).
* ``scheme="rk4"``: classical Runge-Kutta for the smooth (frictionless) arm, four crba + rnea
  per step; a reference for the energy check.

Why not pin.aba with ``model.armature``: the armature is diagonal, but T^T J^(m) T has the
off-diagonal 5-6 term n56 n6 J_m6 (0.031 kg·m², the size of joint 6's own inertia), so ABA
would need a Woodbury correction with two more columns of the inverse mass matrix per solve;
crba plus a 6x6 Cholesky (0.1 µs in numba) is exact and cheaper.

Package layout
--------------
``blocks`` (parameter rows and the plant block builders), ``hooks`` (extra-torque hooks T^(x)),
``wiring`` (:class:`ClosedLoop`, :func:`build_closed_loop`), ``kernels`` (the numba kernels; the
friction laws they evaluate are :mod:`rx90.model.friction.laws`, shared with
:mod:`rx90.model.friction.models`) and ``driver`` (:func:`simulate`, :class:`SimulationResult`). Every
name is re-exported here, so ``from rx90.model.closed_loop import X`` is the way to use them.

Public API
----------
``build_closed_loop(robot, *, settings, presliding, controlled, ...) -> ClosedLoop``;
``simulate(*, robot, q_ref, t_ref, ..., joint_stiffness=None, joint_damping=None) ->
SimulationResult``; ``SimulationResult``; ``ExtraTorque`` (protocol of the extra-torque hook);
``TimeSeriesTorque`` (a time-indexed extra torque, e.g. appended model effects along the reference);
``FrictionChange`` (a bind-only change of the friction block's magnitudes, e.g. appended friction effects);
``transmission_block``, ``check_elasticity``; ``PRESLIDING_MODELS``; the friction block's
parameter rows ``FR_*`` (what a binding hook may change).
"""

from __future__ import annotations

from rx90.model.controller.cascade import BUS_WIDTH, N_JOINTS, Block, ControllerSettings  # noqa: F401  (reachable here before)
from rx90.model.closed_loop.blocks import (  # noqa: F401
    DR_K,
    FR_ACTIVE,
    FR_ARCTAN_C,
    FR_C0,
    FR_C1,
    FR_CT,
    FR_OFFSET,
    FR_DELTA,
    FR_LEVEL_NEG,
    FR_LEVEL_POS,
    FR_MODE,
    FR_QD_S,
    FR_STRIBECK,
    FR_VISC_KIND,
    FR_VISC_MAG,
    FR_VISC_SHAPE,
    G_FLOOR,
    KIND_ARM,
    KIND_EXTRA_TORQUE,
    KIND_FRICTION,
    KIND_SPRING,
    KIND_TRANSMISSION,
    MAX_TRANSMISSION_OMEGA_H,
    PRESLIDING_MODELS,
    CLOSED_LOOP_LAWS,
    ROS2_GAMMA,
    SP_A,
    SP_BZ,
    SP_R0,
    SP_SCALARS,
    SP_T0,
    TR_A,
    TR_D,
    TR_JR,
    TR_K,
    TR_ON,
    VISCOUS_LIMITING,
    VISCOUS_LINEAR,
    VISCOUS_POWER,
    W_FLOOR,
    _FR_ROWS,
    _FZ_ROWS,
    FRICTION_STATE_ROWS,
    FZ_COUNT,
    FZ_DIRECTION,
    FZ_MEMORY,
    FZ_Z,
    MASING_DEPTH,
    _PRESLIDING_CODE,
    _check_transmission_step,
    _dh_constant_part,
    _transmission_omega,
    arm_block,
    check_elasticity,
    drive_sense_block,
    drive_torque_block,
    elastic_rotor_inertia,
    extra_torque_block,
    friction_block,
    spring_block,
    transmission_block,
    transmission_substeps,
)
from rx90.model.closed_loop.hooks import (  # noqa: F401
    ExtraTorque,
    FrictionChange,
    SumTorque,
    TimeSeriesTorque,
    _Hook,
    _as_hook,
    time_series_value,
)
from rx90.model.closed_loop.wiring import (  # noqa: F401
    ClosedLoop,
    _wire,
    build_closed_loop,
)
from rx90.model.closed_loop.kernels import (  # noqa: F401
    N_SCRATCH,
    SCHED_DIVIDER,
    SCHED_KIND,
    SCHED_ORDER,
    S_MASS,
    S_MASS_FACTOR,
    S_VECTORS,
    S_W,
    S_W_FACTOR,
    S_ROTOR,
    S_FRICTION,
    N_SCRATCH_SLOTS,
    new_scratch,
    _transmission_torque,
    _transmission_stage_matrices,
    _rotor_solve,
    Y_FRICTION,
    Y_G0,
    Y_G1,
    Y_K1,
    Y_K1M,
    Y_MODEL,
    Y_OM,
    Y_Q,
    Y_QD,
    Y_RHS,
    Y_RM,
    Y_SLOPE,
    Y_TH,
    Y_VM,
    Y_W0,
    Y_S,
    Y_TAU,
    Y_Z,
    _asperity_level,
    _cholesky,
    _cholesky_solve,
    _drive_sense_kernel,
    _drive_torque_kernel,
    _joint_torques,
    _lugre_state,
    _masing_relax,
    _presliding_relax,
    friction_state,
    _model_friction,
    _model_velocities,
    _plant_blocks,
    _spring_torque_joint2,
    arm_acceleration,
    controller_tick,
    record_bus,
    step_begin,
    step_end,
)
from rx90.model.closed_loop.driver import (  # noqa: F401
    RECORDED_CONTROLLER_SIGNALS,
    RECORDED_SIGNALS,
    RECORDED_TRANSMISSION_SIGNALS,
    SimulationResult,
    _MODEL_WIDE,
    _check_reference,
    _hold,
    _preset_holding,
    _run_rk4,
    _run_ros2,
    simulate,
)
