"""Wiring of the closed loop (thesis figs 2.3, 5.1): :class:`ClosedLoop` and :func:`build_closed_loop`,
the one place where the controller's and the plant's blocks are connected.
See :mod:`rx90.model.closed_loop`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.controller import cascade as ctl
from rx90.model.controller.cascade import BUS_WIDTH, N_JOINTS, Block, ControllerSettings
from rx90.model.arm.robot import Robot
from rx90.model.closed_loop.blocks import (
    PRESLIDING_MODELS, arm_block, check_elasticity, drive_sense_block, drive_torque_block, elastic_rotor_inertia,
    extra_torque_block, friction_block, spring_block, transmission_block
)
from rx90.model.closed_loop.kernels import SCHED_DIVIDER, SCHED_KIND, SCHED_ORDER


# --------------------------------------------------------------------------------------------
# the wired model


@dataclasses.dataclass(eq=False)
class ClosedLoop:
    """Blocks, their connections and the numeric tables the kernels run on.

    ``signals`` maps "block.output" to its row of the signal bus (row 0 is the constant "zero");
    ``ports[b]`` lists the bus rows of block b's inputs then outputs; ``params``/``states`` are
    (n_blocks, rows, BUS_WIDTH); ``tick_order`` the discrete blocks in causal order;
    ``schedule`` (3, n_blocks) packs block kinds, dividers and the tick order for the kernels.
    """

    robot: Robot
    blocks: list[Block]
    connections: list[tuple[str, str]]
    signals: dict[str, int]
    ports: np.ndarray
    params: np.ndarray
    states: np.ndarray
    schedule: np.ndarray
    tick_order: np.ndarray
    settings: ControllerSettings | None
    presliding: str
    controlled: bool

    def block_index(self, name: str) -> int:
        for b, block in enumerate(self.blocks):
            if block.name == name:
                return b
        raise Rx90Error(f"no block {name!r}; blocks: {[blk.name for blk in self.blocks]}")

    def row(self, signal: str) -> int:
        """Bus row of ``"block.output"``."""
        if signal not in self.signals:
            raise Rx90Error(f"no signal {signal!r}; signals: {sorted(self.signals)}")
        return self.signals[signal]

    def state(self, block: str) -> np.ndarray:
        """The state array of a block (view, rows = its declared states)."""
        b = self.block_index(block)
        return self.states[b, : len(self.blocks[b].states)]


def build_closed_loop(
    robot: Robot,
    *,
    settings: ControllerSettings | None = None,
    presliding: str = "lugre",
    controlled: bool = True,
    q0: np.ndarray | None = None,
    qd0: np.ndarray | None = None,
    lugre_stiffness=None,
    lugre_damping_ratio: float | None = None,
    arctan_scale: float | None = None,
    joint_stiffness=None,
    joint_damping=None,
    q_motor0: np.ndarray | None = None,
) -> ClosedLoop:
    """Wire the closed-loop robot model of thesis figs 2.3, 2.4, 2.5 and 5.1 (one place).

    ::

        controller, per motor (thesis figs 2.4, 2.5)

        phi^(r), phid^(r) ─► micro_interpolator ─┬─ phi_i ───────►(+)── eps ──► position_loop ───┐
        250 Hz set-points    cubic, 2 kHz        │               - ▲          PI kp + ki/s       │
                                                 │                phi_meas     + phid_i          │
                                                 ├─ phid_i ──────────────────────────────────────┤
                                                 │                                               ▼ velocity_command
                                                 └─ phid_i, phidd_i ─► feedforward ─── (afv) ──►(+)─► G_in ─►(+)─► kv ─► G_out ─┐
                                                                       k_vf, k_af, G_ff                     - ▲                 │
                                                                            │                 phid_meas ─► G_fb                 │
                                                                            │ (afc) current_aff, current_vff                    │
        (model) torque_feedforward: k_tff (T^T K)^-1 tau_ff(q_r) ── current_tff ─┤                                                   │
                                                                            ▼                                                   │
        current_noise (seeded) ───────────────────────────────────────► amplifier ◄──── current_velocity_loop ──────────────────┘
                                                   sum, clip +-i_max, DAC   │ current i^(m)
        plant (thesis 2.4-2.6, 3.8, 4.12)                                   ▼
        drive_torque: T^(m) = T^T K^(m) i^(m) ──┬─► arm: M^N(q) qdd = T^(m) + T^(x) - c - g - spring - T^(f) ──► q, qd ─┐
        extra_torque: T^(x) (hook) ─────────────┘   spring(q) and friction(qd, z): LuGre | arctan | switching | off     │
        resolver (quantise phi) ◄── phi, phid ◄── drive_sense: phi = T q, phid = T qd ◄─────────────────────────────────┘
          phi_meas ─► position_loop,   phid_meas ─► G_fb,   position_error ─► following_error (e-stop: joint, t)

    Every block declares its inputs and outputs (:class:`rx90.model.controller.cascade.Block`); the
    connection table below is the whole wiring: the acceleration feed-forward reaches either
    the amplifier (afc) or the velocity-loop input (afv), or nothing (off); the model-based torque
    feed-forward (``torque_feedforward`` "model": the model's inverse dynamics along the reference,
    a KUKA-like cabinet's tau_ff) reaches the amplifier or nothing (off); without the
    controller (``controlled=False``) the arm's motor torque is the constant zero signal.
    ``q0``, ``qd0``: initial arm state [rad, rad/s] (default zeros).

    ``joint_stiffness`` (6 values, 0 = rigid) [N·m/rad] and ``joint_damping`` [N·m·s/rad] make
    transmissions elastic (two-mass, :func:`transmission_block`; coupled joints together,
    :func:`check_elasticity`; initial motor angles ``q_motor0``)::

        drive_torque ─► transmission: rotors J_R (T^(m), friction) ─ K, D on A (theta - q) ─► arm links (A^T s)
        transmission.q_motor, qd_motor ─► drive_sense (resolver) and friction
    """
    if presliding not in PRESLIDING_MODELS:
        raise Rx90Error(f"presliding must be one of {PRESLIDING_MODELS}, got {presliding!r}", field="presliding")
    if controlled and settings is None:
        settings = robot.controller_settings()
    q0 = np.zeros(N_JOINTS) if q0 is None else np.asarray(q0, float)
    qd0 = np.zeros(N_JOINTS) if qd0 is None else np.asarray(qd0, float)
    elastic = None
    friction_inertia = None
    if joint_stiffness is not None:
        joint_stiffness, joint_damping = check_elasticity(robot, joint_stiffness, joint_damping)
        if np.any(joint_stiffness > 0):
            elastic = joint_stiffness > 0
            if not controlled:
                raise Rx90Error("elastic joints need the controlled robot", field="joint_stiffness")
            friction_inertia = robot.mass_matrix(q0)  # the friction of elastic joints sits on their rotors J_R
            friction_inertia[elastic, :] = 0.0
            friction_inertia[:, elastic] = 0.0
            friction_inertia += elastic_rotor_inertia(robot, elastic)
    blocks = [
        arm_block(robot, q0, qd0, elastic),
        friction_block(robot, presliding=presliding, q0=q0, stiffness=lugre_stiffness,
                       damping_ratio=lugre_damping_ratio, arctan_scale=arctan_scale, mass_matrix=friction_inertia),
        spring_block(robot),
        extra_torque_block(),
    ]
    side = "arm"  # where the resolver and the friction see the joint motion
    if elastic is not None:
        q_motor0 = q0 if q_motor0 is None else np.asarray(q_motor0, float)
        blocks.append(transmission_block(robot, joint_stiffness, joint_damping, q_motor0, qd0))
        side = "transmission"
    connections = [
        (f"{side}.{'qd_motor' if elastic is not None else 'qd'}", "friction.qd"),
        ("arm.q", "spring.q"),
        ("friction.friction_torque", "arm.friction_torque"),
        ("spring.spring_torque", "arm.spring_torque"),
        ("extra_torque.extra_torque", "arm.extra_torque"),
    ]
    if elastic is not None:
        connections += [("drive_torque.motor_torque", "transmission.motor_torque"), ("arm.q", "transmission.q"),
                        ("arm.qd", "transmission.qd")]
    if controlled:
        mode = settings.acceleration_feedforward
        blocks += [
            drive_sense_block(robot),
            ctl.resolver_block(settings),
            ctl.micro_interpolator_block(settings),
            ctl.position_loop_block(settings),
            ctl.following_error_block(settings, robot.gear_matrix),
            ctl.feedforward_block(settings),
            ctl.torque_feedforward_block(settings),
            ctl.velocity_loop_block(settings),
            ctl.noise_block(),
            ctl.amplifier_block(settings),
            drive_torque_block(robot),
        ]
        connections += [
            ("transmission.q_motor" if elastic is not None else "arm.q", "drive_sense.q"),
            ("transmission.qd_motor" if elastic is not None else "arm.qd", "drive_sense.qd"),
            ("drive_sense.phi", "resolver.phi"),
            ("drive_sense.phid", "resolver.phid"),
            ("micro_interpolator.phi_i", "position_loop.phi_ref"),
            ("micro_interpolator.phid_i", "position_loop.phid_ref"),
            ("resolver.phi_meas", "position_loop.phi_meas"),
            ("position_loop.position_error", "following_error.position_error"),
            ("micro_interpolator.phid_i", "feedforward.phid_ref"),
            ("micro_interpolator.phidd_i", "feedforward.phidd_ref"),
            ("position_loop.velocity_command", "velocity_loop.velocity_command"),
            ("feedforward.velocity_aff" if mode == "afv" else "zero", "velocity_loop.velocity_aff"),
            ("resolver.phid_meas", "velocity_loop.phid_meas"),
            ("velocity_loop.current_velocity_loop", "amplifier.current_velocity_loop"),
            ("feedforward.current_vff", "amplifier.current_vff"),
            ("feedforward.current_aff" if mode == "afc" else "zero", "amplifier.current_aff"),
            ("torque_feedforward.current_tff" if settings.torque_feedforward == "model" else "zero",
             "amplifier.current_tff"),
            ("current_noise.current_noise", "amplifier.current_noise"),
            ("amplifier.current", "drive_torque.current"),
            ("drive_torque.motor_torque", "arm.motor_torque"),
        ]
    else:
        connections.append(("zero", "arm.motor_torque"))
    return _wire(robot, blocks, connections, settings if controlled else None, presliding, controlled)


def _wire(robot, blocks, connections, settings, presliding, controlled) -> ClosedLoop:
    """Assign bus rows to outputs, resolve every input to exactly one source, order the ticks."""
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise Rx90Error(f"duplicate block names in {names}")
    signals = {"zero": 0}
    for block in blocks:
        for output in block.outputs:
            signals[f"{block.name}.{output}"] = len(signals)
    by_name = {b.name: b for b in blocks}
    source_of: dict[str, str] = {}
    for source, destination in connections:
        if source not in signals:
            raise Rx90Error(f"connection from unknown signal {source!r}")
        block_name, _, port = destination.partition(".")
        if block_name not in by_name or port not in by_name[block_name].inputs:
            raise Rx90Error(f"connection to unknown input {destination!r}")
        if destination in source_of:
            raise Rx90Error(f"input {destination!r} connected twice")
        source_of[destination] = source
    max_ports = max(len(b.inputs) + len(b.outputs) for b in blocks)
    ports = np.zeros((len(blocks), max_ports), np.int64)
    for i, block in enumerate(blocks):
        for k, port in enumerate(block.inputs):
            key = f"{block.name}.{port}"
            if key not in source_of:
                raise Rx90Error(f"input {key!r} is not connected")
            ports[i, k] = signals[source_of[key]]
        for k, port in enumerate(block.outputs):
            ports[i, len(block.inputs) + k] = signals[f"{block.name}.{port}"]
    max_prow = max(1, max(b.params.shape[0] for b in blocks))
    max_xrow = max(1, max(b.initial_state.shape[0] for b in blocks))
    params = np.zeros((len(blocks), max_prow, BUS_WIDTH))
    states = np.zeros((len(blocks), max_xrow, BUS_WIDTH))
    for i, block in enumerate(blocks):
        params[i, : block.params.shape[0]] = block.params
        states[i, : block.initial_state.shape[0]] = block.initial_state
    # causal order of the discrete blocks: a block runs after the discrete blocks feeding it
    discrete = [i for i, b in enumerate(blocks) if b.divider > 0]
    producer = {f"{blocks[i].name}.{o}": i for i in discrete for o in blocks[i].outputs}
    depends = {i: {producer[source_of[f"{blocks[i].name}.{p}"]] for p in blocks[i].inputs
                   if source_of[f"{blocks[i].name}.{p}"] in producer} for i in discrete}
    order: list[int] = []
    while len(order) < len(discrete):
        ready = [i for i in discrete if i not in order and depends[i] <= set(order)]
        if not ready:
            raise Rx90Error("algebraic loop among the discrete blocks: " + ", ".join(blocks[i].name for i in discrete if i not in order))
        order.append(ready[0])
    schedule = np.full((3, len(blocks)), -1, np.int64)
    schedule[SCHED_KIND] = [b.kind for b in blocks]
    schedule[SCHED_DIVIDER] = [b.divider for b in blocks]
    schedule[SCHED_ORDER, : len(order)] = order
    return ClosedLoop(robot=robot, blocks=blocks, connections=list(connections), signals=signals, ports=ports,
                      params=params, states=states, schedule=schedule, tick_order=np.array(order, np.int64),
                      settings=settings, presliding=presliding, controlled=controlled)
