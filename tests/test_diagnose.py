"""rx90 diagnose: the candidate library, the selector's statistics, and end to end on the virtual robot.

Two kinds of tests, kept apart:

* **Unit tests of the machinery** (first half) use residuals made here from the candidates' own
  columns plus noise. They check the library (names and columns from one generator, pure torque
  functions, specs that round-trip) and the statistics (Holm, effective sample size, the HAC test's
  level under autocorrelated noise, the greedy selection) — not physics: a test whose truth is the
  candidate's own formula proves only that the fit works.
* **End to end** (second half): virtual-robot measurements (``rx90.pipeline.measure``) whose hidden
  effects are physical mechanisms written independently of the candidates (``rx90.virtual``: a
  thermal state warmed by friction power, worm-gear asperities growing with the motor current,
  LuGre bristles, cogging through T^T, ...). The model comes from the pipeline: Stribeck plateaus
  -> ``fit-friction`` -> ``identify`` (rank by its cross-validation) on an excitation run *without* effects,
  then ``diagnose`` on another run *with* the effect, alone and against the robot's own no-effect
  run of the same excitation (``--baseline``: how issue 29 scores a diagnosis; the naming, magnitude,
  two-effect and out-of-catalogue tests read that one). Alone, the residual also carries the
  identified model's own error. On robot 9017 the old fixed ``n_singular=40`` left 2.2 N·m rms on
  joint 2 (a smooth function of q2 and the joint-2 torque scale, inside the span of the model's own
  gravity and spring columns; position_torque(joint=2) 1.9-2.4 N·m in every run, below its 3.32 N·m
  margin), which hid Coulomb on joint 2, the motor constant, the thermal drift and the heavier head;
  the cross-validated rank (51 of 55) leaves 0.23 N·m there (identify's rms), and then the
  identified pre-sliding of joint 2 was what the no-effect run alone named, until the wrist fit's
  change of session 17 (test_no_effect_run_alone_names_nothing). Measurements are short (one repeat of the default
  4 x 8 s excitation) and made once per module, two at a time.

The false-positive rate (no effect switched on, 20 seeds) is tested on a cheaper equivalent of 20
paired virtual-robot runs: the difference of the residuals of two no-effect seeds, r_A - r_B (what
``--baseline`` diagnoses; the model's own error cancels), circularly shifted against the motion 20
times (same shift on all joints). Every set goes through the full selector with the full catalogue.
"""

from __future__ import annotations

import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from rx90.artefacts import Provenance, load_json, load_table, read_provenance, save_table
from rx90.errors import Rx90Error
from rx90.model.effects import terms as et
from rx90.model.diagnosis.selector import (
    EffectSelector,
    contiguous_blocks,
    effective_sample_size,
    fit_candidate,
    holm_adjust,
    noise_floor,
    regime_masks,
    reversal_guard,
)

from conftest import RX90B

N = 6


# ============================================================================================
# unit tests of the machinery (synthetic residuals made from the candidates' own columns)


@pytest.fixture(scope="module")
def synthetic_context(rx90b):
    """Context along a random periodic trajectory (tests/synthetic.py), 4 periods of 8 s at 250 Hz."""
    from synthetic import random_fourier

    trajectory, fourier = random_fourier(rx90b, seed=3, harmonics=5)
    t = np.arange(int(4 * 2 * np.pi / fourier["omega0"] * 250)) / 250.0
    q, qd, qdd = trajectory(t)
    return et.effect_context(rx90b, t=t, q=q, qd=qd, qdd=qdd)


def test_catalogue_lists_the_required_kinds():
    kinds = {c["name"] for c in et.list_candidates()}
    assert kinds >= {"coulomb", "asymmetric_friction", "viscous_drift", "load_friction", "presliding", "elasticity",
                     "payload", "motor_constant", "ripple"}
    for row in et.list_candidates():
        assert row["description"] and row["joints"] and set(row["joints"]) <= set(range(1, 7))
    load = next(c for c in et.list_candidates() if c["name"] == "load_friction")
    assert load["joints"] == [5, 6]


def test_names_and_columns_come_from_one_generator(synthetic_context, rx90b):
    ctx = synthetic_context
    terms = et.candidate_terms(ctx)
    assert len(terms) > 100
    rng = np.random.default_rng(0)
    for term in terms:
        X = term.columns(ctx)
        assert X.shape == (ctx.n_samples, N, len(term.names)) == (ctx.n_samples, N, term.n_values)
        assert len(set(term.names)) == len(term.names)
        assert np.all(np.isfinite(X)), term
        values = rng.standard_normal(term.n_values)
        assert np.allclose(term.torque(ctx, values), X @ values)
        # only the joints the term says it acts on
        silent = [j for j in range(1, N + 1) if j not in term.joints]
        assert np.all(X[:, [j - 1 for j in silent], :] == 0.0), term
        # the spec rebuilds the same term (as the augmented params/1 metadata does)
        again = et.term_from_spec(json.loads(json.dumps(term.spec())), rx90b.gear_matrix)
        assert again == term and again.names == term.names
        assert np.array_equal(again.columns(ctx), X)
    names = [n for t in terms for n in t.names]
    assert "coulomb_5" in names and "ripple_6_sin_k3" in names


def test_term_from_spec_rejects_bad_specs(rx90b):
    with pytest.raises(Rx90Error, match="unknown effect kind"):
        et.term_from_spec({"kind": "gremlins"})
    with pytest.raises(Rx90Error, match="names"):
        et.term_from_spec({"kind": "coulomb", "joint": 2, "names": ["coulomb_3"]})
    with pytest.raises(Rx90Error, match="joint"):
        et.CoulombFriction(7)
    with pytest.raises(Rx90Error):
        et.LoadFriction(2)


def test_motor_terms_follow_the_gear_matrix(synthetic_context, rx90b):
    """Motor 6 drives joints 5 and 6 (n56): its motor-constant and ripple terms act on both (thesis 2.3)."""
    T = rx90b.gear_matrix
    assert et.MotorConstantError(6, T).joints == (5, 6)
    assert et.TransmissionRipple(6, 3, T).joints == (5, 6)
    assert et.MotorConstantError(2, T).joints == (2,)
    # a motor-constant error of motor 6 is the torque of motor 6 scaled: eps T^T e_6 (T^-T tau)_6
    tau = synthetic_context.tau_model
    X = et.MotorConstantError(6, T).columns(synthetic_context)[:, :, 0]
    motor = np.linalg.solve(T.T, tau.T).T
    assert np.allclose(X, motor[:, 5:6] * T[5][None, :])


def test_holm_and_effective_sample_size():
    adjusted = holm_adjust([0.01, 0.04, 0.03, 0.5])
    assert np.allclose(adjusted, [0.04, 0.09, 0.09, 0.5])
    rng = np.random.default_rng(1)
    white = rng.standard_normal(20000)
    assert effective_sample_size(white) == pytest.approx(20000, rel=0.15)
    ar = np.zeros(20000)
    for k in range(1, ar.size):
        ar[k] = 0.9 * ar[k - 1] + white[k]
    # tau_int of AR(1) with rho 0.9 is (1 + rho)/(1 - rho) = 19
    assert effective_sample_size(ar) == pytest.approx(20000 / 19, rel=0.3)


def test_hac_test_keeps_its_level_under_autocorrelated_noise(synthetic_context):
    """Batch-means Wald test: about alpha false rejections on AR(1) residuals (a naive test has many)."""
    ctx = synthetic_context
    term = et.CoulombFriction(2)
    X = term.columns(ctx)
    rng = np.random.default_rng(2)
    n = ctx.n_samples
    blocks = contiguous_blocks(n, 20)
    rejections, naive = 0, 0
    trials = 200
    for _ in range(trials):
        e = np.zeros((n, N))
        w = rng.standard_normal(n)
        for k in range(1, n):
            e[k, 1] = 0.95 * e[k - 1, 1] + w[k]
        fit = fit_candidate(term, X, e, np.ones(N), blocks, 20, 5)
        rejections += fit.p_value < 0.05
        x = X[:, 1, 0]
        beta = x @ e[:, 1] / (x @ x)
        s = np.std(e[:, 1] - beta * x) / math.sqrt(x @ x)
        naive += abs(beta / s) > 1.96
    assert rejections / trials < 0.1
    assert naive / trials > 0.3


def test_reversal_guard_and_regimes(synthetic_context):
    ctx = synthetic_context
    guard = reversal_guard(ctx, 1, 3)
    flips = np.flatnonzero(np.sign(ctx.qd[1:, 0]) * np.sign(ctx.qd[:-1, 0]) < 0) + 1
    assert flips.size > 0 and all(guard[i - 1 : i + 3, 0].all() for i in flips)
    assert guard[:, 0].mean() < 0.05
    masks = regime_masks(ctx)
    for name in ("velocity_reversal", "standstill", "constant_velocity", "acceleration", "high_load", "early", "late"):
        assert masks[name].shape == (ctx.n_samples, N)
    assert masks["velocity_reversal"][flips, 0].all()
    assert not (masks["acceleration"] & masks["constant_velocity"]).any()


def test_grid_setting_is_the_one_that_explains_most_not_the_most_surely_nonzero():
    """Per kind and joint the selector keeps the grid setting that explains the residual best
    (issue 29: a pre-sliding change x0.31 whose factor-4 column, held-out reduction 0.15, beat the
    factor 0.25, 0.61, on the robust ΔIC; the effect was then not named). Residual 3 (u + v) on
    joint 2: u alike in every block, v from block to block (orthogonal to u in each block). Setting
    "4" is u (fits a third, its leftover 3 v is orthogonal to it block by block: a huge Wald W),
    setting "0.25" is u + 2 v (fits 9/10, with a misfit that changes from block to block)."""
    import types

    n, n_blocks = 8000, 20
    i = np.arange(n)
    rng = np.random.default_rng(7)
    u = np.sin(2 * np.pi * 10 * i / 400)
    v = np.sin(2 * np.pi * 3 * i / 400) * np.repeat(rng.uniform(0.0, 2.0, n_blocks), n // n_blocks)
    residual = np.zeros((n, N))
    residual[:, 1] = 3.0 * (u + v) + 0.05 * rng.standard_normal(n)

    def column(x):
        X = np.zeros((n, N, 1))
        X[:, 1, 0] = x
        return X

    blocks, weights = contiguous_blocks(n, n_blocks), np.ones(N)
    surely = fit_candidate(et.PreslidingStiffness(2, factor=4.0), column(u), residual, weights, blocks, n_blocks, 5)
    most = fit_candidate(et.PreslidingStiffness(2, factor=0.25), column(u + 2 * v), residual, weights, blocks, n_blocks, 5)
    context = types.SimpleNamespace(max_joint_torque=np.ones(N))  # all _judge and _choose read of it
    selector = EffectSelector()
    selector._judge([surely, most], context, n_blocks)
    assert surely.significant and most.significant
    # the premise: the robust ΔIC prefers the setting that explains less (measured -1.4e7 against
    # -3.3e3; held-out reductions 0.38 and 0.92)
    assert surely.delta_ic < most.delta_ic and most.cv_reduction > surely.cv_reduction + 0.3
    [(kind, chosen)] = selector._choose([surely, most], weights, context)
    assert kind == "presliding" and [f.term.factor for f in chosen] == [0.25]


def _synthetic_noise(ctx, rng, scale):
    return rng.standard_normal((ctx.n_samples, N)) * scale


def test_selector_names_a_synthetic_effect_with_its_magnitude(synthetic_context, rx90b):
    """Machinery: residual = ripple of motor 2 (the candidate's own formula) + white noise."""
    ctx = synthetic_context
    rng = np.random.default_rng(3)
    noise = 0.002 * rx90b.max_joint_torque
    truth = et.TransmissionRipple(2, 4, rx90b.gear_matrix)
    residual = _synthetic_noise(ctx, rng, noise) + truth.torque(ctx, [0.8, 0.5, 0, 0, 0, 0])
    selector = EffectSelector().fit(residual, ctx, et.candidate_terms(ctx))
    rows = selector.effects_summary()
    assert [r["name"] for r in rows] == ["ripple"]
    term = rows[0]["terms"][0]
    assert term["spec"]["motor"] == 2 and term["spec"]["order"] == 4
    assert term["magnitude"] == pytest.approx(math.hypot(0.8, 0.5), abs=4 * term["std"] + 0.02)
    assert rows[0]["evidence"]["window_reduction"] > 0.3


def test_selector_on_noise_alone_names_nothing(synthetic_context, rx90b):
    ctx = synthetic_context
    rng = np.random.default_rng(4)
    named = 0
    for _ in range(3):
        residual = _synthetic_noise(ctx, rng, 0.002 * rx90b.max_joint_torque)
        named += bool(EffectSelector().fit(residual, ctx, et.candidate_terms(ctx)).effects_)
    assert named == 0


def test_paired_high_frequency_test_keeps_its_level_and_finds_a_fast_torque():
    """Run against baseline, block by block: two noise draws of one nonstationary noise pass; a fast
    torque on one joint of the run (cogging-like, 20 % of the noise) is found there only."""
    from rx90.model.diagnosis.selector import high_frequency_excess

    rng = np.random.default_rng(4)
    n = 8000
    level = 0.02 * (1.0 + 3.0 * np.sin(np.linspace(0, 6, n)) ** 2)[:, None]  # noise level along the motion
    segment = np.zeros(n, int)
    resolved = np.ones((n, 6), bool)
    blocks = contiguous_blocks(n, 20)
    p_null = []
    for _ in range(20):
        run, base = level * rng.standard_normal((n, 6)), level * rng.standard_normal((n, 6))
        p_null += [row["p_value"] for row in high_frequency_excess(run, base, segment, resolved, blocks)]
    assert np.mean(np.asarray(p_null) < 0.05) < 0.1  # about its level (5 %) under the null
    run, base = level * rng.standard_normal((n, 6)), level * rng.standard_normal((n, 6))
    run[:, 2] += 0.2 * 0.02 * 4 * np.sin(2.1 * np.arange(n))
    rows = high_frequency_excess(run, base, segment, resolved, blocks)
    assert rows[2]["p_value"] < 1e-4 and rows[2]["ratio"] > 1.1
    assert all(row["p_value"] > 1e-3 for k, row in enumerate(rows) if k != 2)


def test_noise_floor_ignores_smooth_structure():
    rng = np.random.default_rng(5)
    t = np.arange(5000) / 250
    r = np.sin(2 * np.pi * 0.3 * t)[:, None] * np.ones(6) * 5 + 0.1 * rng.standard_normal((5000, 6))
    assert noise_floor(r) == pytest.approx(np.full(6, 0.1), rel=0.1)


# ============================================================================================
# end to end on the virtual robot

#: effect (virtual robot name, default magnitude) -> (named kind, joints that must be named,
#: joints that may be named)
EXPECTED = {
    "coulomb": ("coulomb", {1, 2, 3, 4}, set(range(1, 7))),
    "ripple": ("ripple", {1, 2}, set(range(1, 7))),
    "payload_error": ("payload", {2, 3}, set(range(1, 7))),
    "motor_constant": ("motor_constant", {2}, {2}),
    "load_friction": ("load_friction", set(), {5, 6}),
    # the plant's thermal nodes warm with their joint's friction power: which joint warms most is the
    # plant's (joint 6 on this run, +6 K in 32 s); test_named_magnitudes checks it against the log
    "thermal": ("viscous_drift", set(), set(range(1, 7))),
}
#: below the base model's own friction error on this plant (issue 17: the GMS wrist friction leaves
#: 0.047 N·m rms on joint 5, the drawn load friction adds 0.017 N·m rms there): not named, and never
#: named as something else (test_effect_below_the_base_error_is_not_named_wrongly); against the
#: baseline run it is below what one pair of 32 s runs resolves (measured on robot 9017: load_friction
#: (motor=5) 0.38 N·m, Wald p 0.012, beyond its 0.145 margin p 0.064; Holm over the pass: p 1)
BELOW_DETECTION = {"load_friction"}
TWO_EFFECTS = "payload_error,ripple"  # the heavier head (3 N·m on joint 2) is the larger
DIAGNOSED_SEED = 2
SECOND_NULL_SEED = 3
OUTSIDE_TIMES = (12.3, 20.9)  # s: bursts injected into the no-effect measurement (joint 3)


def _measure_job(args):
    """Worker: one virtual-robot measurement (the only place the tests make data with the virtual robot)."""
    kind, out, effects, seed = args
    from rx90.pipeline.fit_friction import run_fit_friction
    from rx90.pipeline.measure import run_measure_excitation, run_measure_stribeck

    if kind == "stribeck":
        m = run_measure_stribeck(robot=RX90B, out=Path(out), quick=True, seed=seed)
        run_fit_friction(data=m.measurement_path, out=Path(out) / "friction", robot=RX90B, figures=False)
        return str(Path(out) / "friction" / "friction.parquet")
    # a name alone gets a magnitude drawn for this measurement (seeded), as the blind study does: the
    # virtual robot would give it its robot's own magnitude, the same in every test
    from rx90.virtual.effects import parse_effects
    from rx90.virtual.hidden import draw_effects

    m = run_measure_excitation(robot=RX90B, out=Path(out), effects=draw_effects(parse_effects(effects), seed), seed=seed,
                               repeats=1)
    return str(m.measurement_path)


#: the diagnoses whose figures are drawn: one with an effect named (its figures are checked in
#: test_diagnosis_artefacts_and_summary_shape) and one without (the figures' no-effect branch);
#: the others' figures (about 7 s each) are not looked at, and ``figures`` is not an argument of
#: the up-to-date check
FIGURES = {"none", "payload_error"}
#: the runs diagnosed alone as well as against the baseline: the no-effect run (the model's own error,
#: test_no_effect_run_alone_names_nothing), coulomb (its augmented params, test_augmented_params_...)
#: and payload_error (the figures and the summary's shape); the other runs are read only paired
ALONE = ("none", "coulomb", "payload_error")


def _diagnose_job(args):
    out, params, data, figures, baseline = args
    from rx90.pipeline.diagnose import run_diagnose

    result = run_diagnose(robot_path=RX90B, params=Path(params), data=[Path(d) for d in data], out=Path(out), figures=figures,
                          baseline=[Path(b) for b in baseline] if baseline else None)
    return str(result.diagnosis_path)


def _inject_outside_effect(source: Path, target: Path) -> Path:
    """An effect outside the catalogue: decaying 31 Hz bursts on joint 3 (a loose cable, a knock)."""
    df, prov = load_table(source, "measurement/1")
    t = df["t"].to_numpy()
    burst = np.zeros_like(t)
    for t0 in OUTSIDE_TIMES:
        s = t - t0
        burst += np.where(s >= 0, 1.5 * np.exp(-s / 0.15) * np.sin(2 * np.pi * 31.0 * s), 0.0)
    df["tau3"] = df["tau3"] + burst
    target.parent.mkdir(parents=True, exist_ok=True)
    save_table(target, df, Provenance.new("measurement/1", "tests.inject", {}, extra=prov.extra))
    return target


@pytest.fixture(scope="module")
def virtual(tmp_path_factory):
    """Friction fit, identification without effects, and the diagnosed measurements (two at a time)."""
    from rx90.pipeline.identify import run_identify

    root = tmp_path_factory.mktemp("virtual")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        friction_job = pool.submit(_measure_job, ("stribeck", str(root / "stribeck"), None, 0))
        ident_job = pool.submit(_measure_job, ("excitation", str(root / "ident"), None, 1))
        effects = {"none": None, **{name: name for name in EXPECTED}, "two": TWO_EFFECTS}
        jobs = {name: pool.submit(_measure_job, ("excitation", str(root / name), eff, DIAGNOSED_SEED))
                for name, eff in effects.items()}
        jobs["none_b"] = pool.submit(_measure_job, ("excitation", str(root / "none_b"), None, SECOND_NULL_SEED))
        friction = Path(friction_job.result())
        ident = Path(ident_job.result())
        # the rank by the identification's own cross-validation (51 of 55 on robot 9017): the old fixed 40
        # was the old robot's and leaves 2.2 N·m rms on this one's joint 2 (module docstring)
        identified = run_identify(robot_path=RX90B, data=[ident], friction=friction, out=root / "identify",
                                  figures=False)
        params = identified.params_path
        measurements = {name: Path(job.result()) for name, job in jobs.items()}
        measurements["outside"] = _inject_outside_effect(measurements["none"], root / "outside" / "excitation.parquet")
        paired = [n for n in measurements if n != "none_b"]
        # every run against the robot's own no-effect run of the same excitation (none_b, another noise
        # seed): PAIRED; and ALONE (the model's own error included) the runs the tests read alone
        names = list(ALONE)
        jobs = [(str(root / f"diag_{n}"), str(params), [str(measurements[n])], n in FIGURES, None) for n in names]
        jobs += [(str(root / f"paired_{n}"), str(params), [str(measurements[n])], False, [str(measurements["none_b"])])
                 for n in paired]
        diagnosed = list(pool.map(_diagnose_job, jobs))
        diagnoses = {n: Path(p) for n, p in zip(names, diagnosed)}
        against = {n: Path(p) for n, p in zip(paired, diagnosed[len(names):])}
    return {"root": root, "params": params, "measurements": measurements, "diagnoses": diagnoses, "paired": against,
            "friction": friction}


def _summary(virtual, name):
    return load_json(virtual["diagnoses"][name], "diagnosis/1")


def _paired(virtual, name):
    """The diagnosis of run ``name`` against the robot's own no-effect run (``--baseline``, issue 29)."""
    return load_json(virtual["paired"][name], "diagnosis/1")


def _truth(measurement: Path) -> dict:
    return load_json(measurement.with_name(measurement.stem + ".truth.json"))


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_no_effect_switched_on_names_nothing(virtual):
    """Against the robot's own no-effect run (another noise seed), nothing is named or left unexplained."""
    summary = _paired(virtual, "none")
    assert summary["effects"] == [] and summary["unexplained"] == [], (summary["effects"], summary["unexplained"])
    assert summary["conclusion"] == "no significant missing effect found"
    assert summary["residual_rms_after"] == pytest.approx(summary["residual_rms_before"])


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_no_effect_run_alone_names_nothing(virtual):
    """Alone (the model's own error in the residual) the no-effect run names nothing. Until session 17 it
    named the identified model's own pre-sliding on joint 2 (presliding(joint=2, factor=0.5), Holm p
    4e-12; a strict xfail): with the wrist's held torque taken per velocity where it departs from its
    mean (rx90.model.friction.fit.WristStribeckFit) the identified model changed and that candidate is
    no longer among the first three; joint 2's structured residual is reported unexplained instead."""
    summary = _summary(virtual, "none")
    assert summary["effects"] == [], summary["conclusion"]


@pytest.mark.parametrize("effect", [pytest.param(e, marks=pytest.mark.xfail(
    strict=True, reason="against the robot's own baseline, one 32 s pair does not resolve it: load_friction(motor=5) "
    "0.38 N·m, Wald p 0.012, Holm p 1 (robot 9017); alone, below the base model's friction error (issue 17)"))
    if e in BELOW_DETECTION else e for e in sorted(EXPECTED)])
@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_hidden_effect_is_named_first_on_its_joints(virtual, effect):
    """Each hidden effect, its run judged against the robot's own no-effect run of the same excitation
    (``--baseline``, issue 29 item 6: the study scores every run so). Alone, the run's residual carries the
    identified model's own error on robot 9017 (module docstring): its joint-2 pre-sliding was named in
    every run before session 17, first in the thermal run."""
    kind, required, allowed = EXPECTED[effect]
    summary = _paired(virtual, effect)
    assert summary["effects"], f"{effect}: nothing named; passes {summary['passes'][0]['ranking'][:3]}"
    first = summary["effects"][0]
    assert first["name"] == kind, [e["name"] for e in summary["effects"]]
    joints = set(first["joints"])
    assert required <= joints <= allowed and joints, (effect, first["joints"])
    # in the located windows the fitted torque dominates what is left: at least sqrt(3) x (the residual
    # would halve there if nothing else were; the real plant's base error can cancel part of the effect
    # in the same windows, so the rms before is not the measure)
    evidence = first["evidence"]
    assert evidence["window_dominance"] >= math.sqrt(3.0), evidence["windows"]
    assert evidence["windows"] and all(w["joint"] in joints for w in evidence["windows"])
    # the evidence: Holm-adjusted significance, held-out reduction, stable over the splits
    assert all(t["p_adjusted"] < 0.01 for t in evidence["terms"])
    assert evidence["cv_reduction"] > 0.1 and evidence["sign_agreement"] >= 0.8
    before, after = summary["residual_rms_before"], summary["residual_rms_after"]
    assert sum(a**2 for a in after) < sum(b**2 for b in before)


def _paired_magnitudes(virtual, effect: str, specs: list[dict]) -> list[float]:
    """The selector's first-pass joint fit of the terms ``specs`` (a named effect's) on the effect's run
    against the robot's no-effect run (residual minus the baseline's on the same samples, the selector's
    weights and nuisance): the magnitude the hidden effect added, which the paired diagnosis names. The
    base model's own error of the candidate's form (the identified LuGre friction is not the plant's GMS
    friction; the joint-2 torque scale) is in both runs and cancels."""
    from rx90.model.diagnosis.selector import _CompositeTerm, contiguous_blocks, reversal_guard
    from rx90.pipeline.diagnose import baseline_residual, context_of, model_torque, prepare_samples
    from rx90.pipeline.models import model_presliding, robot_from_params

    robot = robot_from_params(RX90B, virtual["params"])
    mode = model_presliding(robot, virtual["params"])
    terms = [et.term_from_spec(spec, robot.gear_matrix) for spec in specs]
    composite = _CompositeTerm(terms)
    k = np.cumsum([0] + [t.n_values for t in terms])
    samples = prepare_samples(robot, [virtual["measurements"][effect]], presliding=mode)
    ctx = context_of(robot, samples)
    residual = samples.tau - model_torque(robot, ctx) - baseline_residual(robot, samples, [virtual["measurements"]["none_b"]])
    keep = (~reversal_guard(ctx, 1, 3)).astype(float)
    weights = 1.0 / np.sqrt(np.mean((residual * keep) ** 2, axis=0))
    asperity = [i for i, n in enumerate(ctx.friction_names) if n.startswith("T_aBL")]
    fit = fit_candidate(composite, composite.columns(ctx), residual, weights, contiguous_blocks(ctx.n_samples, 20),
                        20, 5, keep, ctx.friction_columns[:, :, asperity])
    return [t.summary(v, fit.covariance[a:b, a:b])["magnitude"]
            for t, v, a, b in zip(terms, composite.split(fit.values), k[:-1], k[1:])]


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_named_magnitudes_agree_with_the_hidden_truth(virtual):
    """The fitted magnitudes against the virtual robot's truth (its *.truth.json, scoring only).

    The magnitudes are drawn per seed (issue 17), so each expectation is read from the truth file:
    the Coulomb level VALUE x T_max, the ripple's joint-side amplitudes n_1 x its motor amplitudes
    (3 and 6 periods per motor revolution), the head's extra mass, the motor constant's
    1/(1 + VALUE) - 1 seen through the nominal K2. Where the base model's own error has the
    candidate's form (a friction level, a torque scale on the spring-loaded joint 2), it is in the
    robot's no-effect run too: each run is diagnosed against it (``--baseline``), and the named
    magnitude is what the hidden effect added.
    """
    t_max = np.array([318.0, 166.0, 76.0, 34.0, 29.0, 11.0])

    def terms(effect):
        return {t["term"]: t for t in _paired(virtual, effect)["effects"][0]["terms"]}

    coulomb = terms("coulomb")
    level = _truth(virtual["measurements"]["coulomb"])["effects"]["coulomb"]
    # the level's own pre-sliding (its companion terms, issue 29) is fitted with it: refit them all
    labels = [f"coulomb(joint={j})" for j in range(1, 7)]
    companions = [label for label in coulomb if label not in labels]
    assert all(label.startswith("presliding(") for label in companions), companions
    named = [coulomb[label] for label in labels]
    added = _paired_magnitudes(virtual, "coulomb", [coulomb[label]["spec"] for label in labels + companions])[:6]
    assert [t["magnitude"] for t in named] == pytest.approx(added, rel=1e-6)
    # joint 6 shares the wrist's coupled friction model c with joint 5 (thesis 3.49): the re-fitted
    # levels of the plant's GMS wrist and joint 5's own added level leak into it. Measured against the
    # baseline on robot 9017: named/true 1.024, 1.014, 1.058, 0.992, 1.038, 0.933 on joints 1-6 (alone,
    # before the baseline, joint 6 was +21 % on the old robot)
    for j, rel in zip(range(1, 7), (0.1, 0.1, 0.1, 0.1, 0.1, 0.2)):
        assert added[j - 1] == pytest.approx(level * t_max[j - 1], rel=rel), (j, named[j - 1]["magnitude"], added[j - 1])
    truth = _truth(virtual["measurements"]["ripple"])
    ripple = terms("ripple")
    assert {t["spec"]["order"] for t in ripple.values()} <= {3, 6}  # 3 periods per motor revolution and 6
    details = truth["effect_details"]["ripple"]
    assert ripple["ripple(motor=1, order=3)"]["magnitude"] == pytest.approx(101.0 * details["motor_amplitude_Nm"][0], rel=0.15)
    assert ripple["ripple(motor=1, order=6)"]["magnitude"] == pytest.approx(101.0 * details["second_amplitude_Nm"][0], rel=0.15)
    payload = terms("payload_error")["payload()"]
    truth = _truth(virtual["measurements"]["payload_error"])
    head, error = truth["payload"]["mass"], truth["effects"]["payload_error"]
    assert payload["magnitude"] == pytest.approx(head - head / (1 + error), rel=0.2)
    motor = terms("motor_constant")["motor_constant(motor=2)"]
    value = _truth(virtual["measurements"]["motor_constant"])["effects"]["motor_constant"]
    added = _paired_magnitudes(virtual, "motor_constant", [motor["spec"]])
    assert motor["magnitude"] == pytest.approx(added[0], rel=1e-6)
    # measured with the nominal K2; against the baseline 1.016 x the truth on robot 9017
    assert added[0] == pytest.approx(1 / (1 + value) - 1, rel=0.2), motor["magnitude"]
    drifts = list(terms("thermal").values())
    assert all(d["magnitude"] < 0 for d in drifts)  # warmer oil, less viscous friction (thesis 3.66)
    # on the joint that warmed most in the log (what the engineer sees, not the truth), and on other
    # warming joints only: every thermal node of the plant warms with its joint's friction power
    df, _ = load_table(virtual["measurements"]["thermal"], "measurement/1")
    warming = [df[f"temperature{j}"].iloc[-1] - df[f"temperature{j}"].iloc[0] for j in range(1, 7)]
    joints = {d["spec"]["joint"] for d in drifts}
    assert int(np.argmax(warming)) + 1 in joints and all(warming[j - 1] > 0 for j in joints), (joints, warming)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_effect_below_the_base_error_is_not_named_wrongly(virtual):
    """An effect the data cannot resolve against the baseline is not named as something else."""
    for effect in BELOW_DETECTION:
        named = [e["name"] for e in _paired(virtual, effect)["effects"]]
        assert named in ([], [EXPECTED[effect][0]]), (effect, named)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_two_effects_larger_first_second_on_a_second_pass(virtual):
    summary = _paired(virtual, "two")
    names = [e["name"] for e in summary["effects"]]
    assert names[:2] == ["payload", "ripple"], names
    assert summary["effects"][0]["passes"] == [1] and summary["effects"][1]["passes"][0] == 2
    assert summary["passes"][0]["named"] == "payload" and summary["passes"][1]["named"] == "ripple"


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_effect_outside_the_catalogue_is_reported_unexplained(virtual):
    summary = _paired(virtual, "outside")
    assert not any(3 in e["joints"] for e in summary["effects"]), summary["effects"]
    rows = [u for u in summary["unexplained"] if u["joint"] == 3]
    assert rows, summary["unexplained"]
    windows = rows[0]["windows"]
    for t0 in OUTSIDE_TIMES:
        assert any(w["t_start"] - 0.05 <= t0 + 0.3 and w["t_end"] >= t0 for w in windows[:4]), (t0, windows)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_false_positive_rate_over_20_noise_realisations(virtual, rx90b):
    """No effect in >= 19 of 20 paired residual sets: the difference of the robot's two no-effect runs
    (the model's own error cancels, as in ``--baseline``; without it the identified model's joint-2
    pre-sliding is named in every set, test_no_effect_run_alone_names_nothing), circularly shifted
    against the motion 20 times."""
    from rx90.pipeline.diagnose import context_of, model_torque, prepare_samples
    from rx90.pipeline.models import model_presliding, robot_from_params

    robot = robot_from_params(RX90B, virtual["params"])
    mode = model_presliding(robot, virtual["params"])
    residuals, context = [], None
    for name in ("none", "none_b"):
        samples = prepare_samples(robot, [virtual["measurements"][name]], presliding=mode)
        ctx = context_of(robot, samples)
        residuals.append(samples.tau - model_torque(robot, ctx))
        context = context or ctx
    noise = residuals[0] - residuals[1]
    terms = et.candidate_terms(context)
    rng = np.random.default_rng(20)
    shifts = rng.choice(np.arange(200, context.n_samples - 200), size=20, replace=False)
    named = []
    for shift in shifts:
        residual = np.roll(noise, int(shift), axis=0)
        selector = EffectSelector().fit(residual, context, terms, baseline=np.roll(residuals[1], int(shift), axis=0))
        named.append([e.kind for e in selector.effects_])
    false_positives = sum(bool(n) for n in named)
    assert false_positives <= 1, named


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_augmented_params_evaluate_the_appended_effect(virtual):
    """params_augmented: identified rows, then group-"effect" rows; the effect re-evaluates from the file."""
    from rx90.pipeline.diagnose import context_of, load_appended_effects, model_torque, prepare_samples
    from rx90.pipeline.models import model_presliding, robot_from_params

    out = virtual["diagnoses"]["coulomb"].parent
    base, _ = load_table(virtual["params"], "params/1")
    aug, prov = load_table(out / "params_augmented.parquet", "params/1")
    assert list(aug["name"][: len(base)]) == list(base["name"])
    extra = aug.iloc[len(base):]
    assert set(extra["group"]) == {"effect"} and "coulomb_1" in set(extra["name"])
    assert list(aug["index"]) == list(range(len(aug)))
    assert "coulomb" in prov.extra["model_version"] and prov.extra["diagnosis"].endswith("diagnosis.json")
    assert prov.command == "rx90 diagnose"
    robot = robot_from_params(RX90B, out / "params_augmented.parquet")
    assert np.allclose(robot.parameters, robot_from_params(RX90B, virtual["params"]).parameters)
    effects = load_appended_effects(out / "params_augmented.parquet", robot)
    kinds = [t.kind for t, _ in effects]  # the levels, then their own pre-sliding (companion terms)
    assert kinds[:kinds.count("coulomb")] == ["coulomb"] * kinds.count("coulomb") and kinds.count("coulomb") >= 4
    assert set(kinds) <= {"coulomb", "presliding"}
    samples = prepare_samples(robot, [virtual["measurements"]["coulomb"]],
                              presliding=model_presliding(robot, out / "params_augmented.parquet"))
    ctx = context_of(robot, samples)
    augmented = model_torque(robot, ctx, effects)
    summary = load_json(out / "diagnosis.json")
    rms = np.sqrt(np.mean((samples.tau - augmented) ** 2, axis=0))
    assert np.allclose(rms, summary["residual_rms_after"], rtol=1e-6)
    # a second diagnosis of the augmented model on the same data finds nothing more of that kind
    from rx90.pipeline.diagnose import run_diagnose

    again = run_diagnose(robot_path=RX90B, params=out / "params_augmented.parquet",
                         data=[virtual["measurements"]["coulomb"]], out=virtual["root"] / "again", figures=False)
    assert not any(e["name"] == "coulomb" and set(e["joints"]) & {1, 2, 3} for e in again.summary["effects"])
    assert again.summary["model"]["appended_before"]


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_diagnosis_artefacts_and_summary_shape(virtual):
    out = virtual["diagnoses"]["payload_error"].parent
    prov = read_provenance(out / "diagnosis.json")
    assert prov.schema == "diagnosis/1" and prov.command == "rx90 diagnose"
    summary = _summary(virtual, "payload_error")
    for key in ("effects", "residual_rms_before", "residual_rms_after", "regimes", "worst_windows", "whiteness_before",
                "whiteness_after", "unexplained", "bands", "drift"):
        assert key in summary
    assert len(summary["residual_rms_before"]) == len(summary["residual_rms_after"]) == 6
    effect = summary["effects"][0]
    assert {"name", "joints", "magnitude", "std", "evidence"} <= set(effect)
    assert len(effect["magnitude"]) == len(effect["std"]) == len(effect["terms"])
    assert set(summary["regimes"]) >= {"velocity_reversal", "standstill", "constant_velocity", "acceleration",
                                       "high_load", "early", "late"}
    assert summary["worst_windows"] and {"joint", "t_start", "t_end", "rms", "regime", "file"} <= set(summary["worst_windows"][0])
    for name in ("residuals.png", "rms_before_after.png", "whiteness.png"):
        assert (out / name).stat().st_size > 10_000


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_run_diagnose_skips_when_up_to_date_and_rejects_bad_input(virtual, tmp_path):
    from rx90.pipeline.diagnose import run_diagnose

    out = virtual["diagnoses"]["none"].parent
    again = run_diagnose(robot_path=RX90B, params=virtual["params"], data=[virtual["measurements"]["none"]], out=out)
    assert again.skipped and again.summary["effects"] == _summary(virtual, "none")["effects"]
    with pytest.raises(Rx90Error, match="at least one measurement"):
        run_diagnose(robot_path=RX90B, params=virtual["params"], data=[], out=tmp_path)
    bad = tmp_path / "bad.parquet"
    df, prov = load_table(virtual["measurements"]["none"], "measurement/1")
    df.loc[5, "tau2"] = np.nan
    save_table(bad, df, prov)
    with pytest.raises(Rx90Error, match="NaN"):
        run_diagnose(robot_path=RX90B, params=virtual["params"], data=[bad], out=tmp_path)
    with pytest.raises(Rx90Error):
        run_diagnose(robot_path=RX90B, params=virtual["friction"], data=[virtual["measurements"]["none"]], out=tmp_path)


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_diagnosis_against_a_baseline_run(virtual, tmp_path):
    """--baseline (issue 29): the second no-effect run against the first names nothing and leaves nothing
    unexplained (the model's own structure cancels); the Coulomb run against it names Coulomb first, its
    own pre-sliding inside it; a baseline whose samples do not pair is refused, naming the file."""
    from rx90.pipeline.diagnose import run_diagnose

    reference = [virtual["measurements"]["none_b"]]
    clean = run_diagnose(robot_path=RX90B, params=virtual["params"], data=[virtual["measurements"]["none"]],
                         baseline=reference, out=tmp_path / "clean", figures=False).summary
    assert clean["effects"] == [] and clean["unexplained"] == [], (clean["effects"], clean["unexplained"])
    assert clean["baseline"]["files"] == [str(reference[0])] and clean["settings"]
    coulomb = run_diagnose(robot_path=RX90B, params=virtual["params"], data=[virtual["measurements"]["coulomb"]],
                           baseline=reference, out=tmp_path / "coulomb", figures=False).summary
    assert [e["name"] for e in coulomb["effects"]] == ["coulomb"], coulomb["effects"]
    short = tmp_path / "short.parquet"
    df, prov = load_table(reference[0], "measurement/1")
    save_table(short, df.iloc[: int(0.6 * len(df))].reset_index(drop=True), prov)  # fewer whole periods
    with pytest.raises(Rx90Error, match="do not pair") as info:
        run_diagnose(robot_path=RX90B, params=virtual["params"], data=[virtual["measurements"]["none"]],
                     baseline=[short], out=tmp_path / "short")
    assert info.value.file == str(short)
    with pytest.raises(Rx90Error, match="one baseline per measurement"):
        run_diagnose(robot_path=RX90B, params=virtual["params"], data=[virtual["measurements"]["none"]],
                     baseline=[short, short], out=tmp_path / "short")


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_identify_combines_the_stribeck_fits_friction_magnitudes(virtual, tmp_path):
    """identify with friction/1 takes its magnitudes and standard errors as measured values (default
    "combined"); "free" leaves them to the torques (thesis 4.28). Either way the summary says which."""
    from rx90.pipeline.identify import run_identify
    from rx90.pipeline.models import read_friction

    summary = load_json(virtual["root"] / "identify" / "identify.summary.json")
    assert summary["friction_magnitudes"] == "combined"
    measured = summary["friction_measured"]
    friction_file = read_friction(virtual["friction"])
    friction, std = friction_file.friction, friction_file.standard_errors()
    names = [n for n in summary["identifiable"] + summary["not_identifiable"] if n.startswith(("T_aBL", "c_v", "T_vl"))]
    assert sorted(measured) == sorted(names)  # every magnitude the Stribeck fit measured
    assert [m["value"] for m in measured.values()] == pytest.approx(list(friction.linear_values))
    assert [m["std"] for m in measured.values()] == pytest.approx(list(std))
    # each level at rest, identified minus measured, in the Stribeck fit's standard errors
    for m in measured.values():
        assert m["shift_std"] == pytest.approx((m["identified"] - m["value"]) / m["std"])
    far = max(measured, key=lambda n: abs(measured[n]["shift_std"]))
    assert summary["friction_farthest"] == {"name": far, "shift_std": measured[far]["shift_std"]}
    combined = {n: m["shift_std"] for n, m in measured.items() if n.startswith("T_aBL")}
    ident = virtual["root"] / "ident" / "excitation.parquet"  # the fixture's identification data
    free = run_identify(robot_path=RX90B, data=[ident], friction=virtual["friction"],
                        out=tmp_path / "free", n_singular=40, figures=False, friction_magnitudes="free").summary
    assert free["friction_magnitudes"] == "free" and "friction_measured" not in free
    free_params, _ = load_table(tmp_path / "free" / "params.parquet", "params/1")
    free_values = dict(zip(free_params["name"], free_params["value"]))
    # left to the torques, the levels at rest move many standard errors off the steady-state curve
    shifts = {n: (free_values[n] - m["value"]) / m["std"] for n, m in measured.items() if n.startswith("T_aBL")}
    # measured here: combined at most 3.0 standard errors off (T_aBL_2), free up to 18.0 (T_aBL_1) on the same data
    assert max(abs(v) for v in combined.values()) < 4, combined
    assert max(abs(v) for v in shifts.values()) > 3 * max(abs(v) for v in combined.values()), (combined, shifts)
    # a friction/1 without standard errors has nothing to combine: identify says so and solves free
    table, prov = load_table(virtual["friction"], "friction/1")
    for column in [c for c in table.columns if c.endswith("_std")]:
        table[column] = np.nan
    bare = tmp_path / "bare" / "friction.parquet"
    bare.parent.mkdir()
    save_table(bare, table, Provenance.new("friction/1", "tests.strip_std", {}, extra=prov.extra))
    stripped = run_identify(robot_path=RX90B, data=[ident], friction=bare, out=tmp_path / "stripped", n_singular=40,
                            figures=False).summary
    assert stripped["friction_magnitudes"] == "free" and "friction_measured" not in stripped
    with pytest.raises(Rx90Error, match="friction-magnitudes|friction magnitudes"):
        run_identify(robot_path=RX90B, data=[virtual["measurements"]["none_b"]], friction=virtual["friction"],
                     out=tmp_path / "bad", friction_magnitudes="fixed")
    assert not (tmp_path / "bad").exists()
