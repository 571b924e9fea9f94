"""How sure the identified parameters are, which of them matter, and a pass/fail verdict per joint.

:func:`parameter_uncertainty`: per identifiable (base) parameter the standard deviation from the
covariance (thesis 4.66) as a percentage of the value, %σ = 100 σ_k / |p_k| (the thesis's
"relative standard deviation"; above ~10 % the data barely fix it), and whether it is *essential*:
fixing p_k at its prior and re-adjusting the others changes the residual by more than
:data:`ESSENTIAL_RMS_INCREASE`. That is computed from the existing problem without a new solve:
for the linear least-squares estimate with covariance C, the estimate with p_k held at the prior is
p' = p - (p_k - prior_k) C[:, k] / C_kk (the constrained least-squares update, exact for the
linear problem in the kept subspace), and its residual per joint is the quadratic form of the
accumulated filtered statistics (:class:`~rx90.model.identification.problem.JointStatistics`). The
statistics are the problem's own (identify: the training rows; validate: another measurement,
held out).

:func:`joint_verdict`: pass/fail per joint of a model on a measurement, with the reasons. Thresholds
and why:

* noise floor, :data:`NOISE_RATIO_MAX` = 3: the filtered residual's rms against the measurement
  noise through the same filter (the noise estimated from the data as identify does: the repeats'
  spread or the spectrum above the motion's band, σ_f = σ sqrt(2 f_c / f_s)). A complete model
  leaves the noise (ratio 1); at 3 the model error's rms is sqrt(3² - 1) = 2.8 σ_f, beyond that the
  residual is mostly model error. Not assessed (reason given) when the noise is unknown.
* bias over time, :data:`BIAS_Z_MAX` = 3.5: the residual is cut into :data:`BIAS_BLOCKS` time blocks;
  each block's mean and the straight-line trend (slope) over the run are compared with their
  standard errors under the hypothesis "the residual is the measurement noise": σ_f / sqrt(n_eff)
  for a block mean and σ_f sqrt(12 / (n_eff T²)) for the slope, with n_eff = 2 f_c x duration the
  number of independent samples of noise band-limited to the filter's cut-off f_c (the filtered
  rows are correlated over 1 / (2 f_c); counting rows would overstate the significance). σ_f is
  the noise floor above, or the residual's own rms when the noise is unknown (then only an offset
  or drift large against the whole residual is flagged). 3.5: eight block means and one slope,
  two-sided, about 0.5 % of pure-noise runs flag one (3.2 for 1 %), rounded up because n_eff is an
  approximation. A significant block mean or trend is a slow, systematic error (an offset, a drift,
  a wrong gravity or counterbalance term) that more data do not average away; it is reported
  beside the noise ratio with its size relative to the residual's rms (``block_mean_share``,
  ``trend_share``).
* parameters at their bounds: an active constraint of the consistent estimator (a link on its
  pseudo-inertia boundary, a signed parameter at 0; a massless link like its prior is not counted)
  fails the joints the parameter acts on: the data pushed the estimate past physics, a sign of a
  missing effect or a wrong prior on that joint.

No I/O.
"""

from __future__ import annotations

import re

import numpy as np

#: A parameter is essential when holding it at its prior raises some joint's rms residual by more than this (1 %).
ESSENTIAL_RMS_INCREASE = 0.01
NOISE_RATIO_MAX = 3.0
BIAS_Z_MAX = 3.5
BIAS_BLOCKS = 8


def parameter_uncertainty(names, p, std, identifiable, prior, covariance, stats) -> dict:
    """Per identifiable parameter: value, std, %σ, prior, the rms increase per joint when held at the
    prior (others re-adjusted, module docstring) and ``essential``; and the list of essential names.

    ``stats``: the :class:`~rx90.model.identification.problem.JointStatistics` of the rows the
    residual is taken on. Increases are relative: rms'/rms - 1 per joint, the largest reported.
    """
    p, std, prior = (np.asarray(x, float) for x in (p, std, prior))
    C = np.asarray(covariance, float)
    base, ref = stats.residual_rms(p)
    rows = {}
    for k in np.flatnonzero(np.asarray(identifiable, bool)):
        ckk = C[k, k]
        entry = {"value": float(p[k]), "std": None if not np.isfinite(std[k]) else float(std[k]),
                 "relative_std_percent": (float(100.0 * std[k] / abs(p[k])) if np.isfinite(std[k]) and p[k] != 0 else None),
                 "prior": float(prior[k])}
        if np.isfinite(ckk) and ckk > 0:
            moved = p - (p[k] - prior[k]) * C[:, k] / ckk
            rms, _ = stats.residual_rms(moved)
            increase = np.where(base > 0, rms / np.where(base > 0, base, 1.0) - 1.0, 0.0)
            j = int(np.argmax(increase))
            entry |= {"rms_increase": float(increase[j]), "rms_increase_joint": j + 1,
                      "essential": bool(increase[j] > ESSENTIAL_RMS_INCREASE)}
        else:
            entry |= {"rms_increase": None, "rms_increase_joint": None, "essential": False}
        rows[names[k]] = entry
    return {"parameters": rows, "essential": [n for n, e in rows.items() if e["essential"]],
            "essential_threshold": ESSENTIAL_RMS_INCREASE}


def parameter_joints(robot) -> dict[str, list[int]]:
    """Per parameter name the joints (1-based) it acts on: link k -> k, motor k -> the joints its gear
    row drives, spring -> 2, a friction magnitude -> the joints of its model's coupling row."""
    out: dict[str, list[int]] = {}
    names, groups = robot.parameter_names, robot.parameter_groups
    G = robot.gear_matrix
    friction_names = [n for n, g in zip(names, groups) if g == "friction"]
    joints_of_friction = []
    C = robot.friction.coupling_matrix
    for m, key in enumerate(robot.friction.model_keys):
        joints_of_friction += [[int(j) + 1 for j in np.flatnonzero(C[m])]] * len(robot.friction.models[key].linear_names)
    fi = 0
    for k, (name, group) in enumerate(zip(names, groups)):
        if group == "link":
            out[name] = [k // 10 + 1]
        elif group == "motor":
            out[name] = [int(j) + 1 for j in np.flatnonzero(G[k - 60])]
        elif group == "spring":
            out[name] = [2]
        else:
            out[name] = joints_of_friction[fi] if fi < len(joints_of_friction) else []
            fi += 1
    assert fi == len(friction_names)
    return out


def _constraint_joints(item: str, joints_of: dict[str, list[int]]) -> list[int]:
    """The joints an active-constraint item of the consistent estimator concerns ([] when not counted)."""
    if "massless" in item:
        return []
    link = re.match(r"link (\d+):", item)
    if link:
        return [int(link.group(1))]
    name = item.split(":", 1)[0].strip()
    return list(joints_of.get(name, []))


def joint_verdict(joints: list[dict], noise_std: np.ndarray | None, t: np.ndarray, residual: np.ndarray,
                  active_constraints: list[str] | None, joints_of: dict[str, list[int]], *,
                  cutoff_hz: float, duration_s: float) -> dict:
    """Pass/fail per joint (module docstring). ``joints``: the filtered residual rows per joint
    (``rms_residual`` [N·m]); ``noise_std`` (6,) the noise through the same filter [N·m] or None;
    ``t`` (n,) [s] and ``residual`` (n, 6) [N·m] the filtered residual in time order (rows may be
    thinned); ``cutoff_hz`` the filter's cut-off and ``duration_s`` the measured time the rows span
    (n_eff = 2 f_c duration);
    ``active_constraints``: the consistent estimator's items (None: not a consistent estimate)."""
    t = np.asarray(t, float)
    residual = np.asarray(residual, float)
    edges = np.linspace(0, t.size, BIAS_BLOCKS + 1).round().astype(int)
    bounds: dict[int, list[str]] = {}
    for item in active_constraints or []:
        for j in _constraint_joints(item, joints_of):
            bounds.setdefault(j, []).append(item)
    out = []
    for j, row in enumerate(joints):
        reasons, checks = [], {}
        rms = float(row["rms_residual"])
        if noise_std is not None and np.isfinite(noise_std[j]) and noise_std[j] > 0:
            ratio = rms / float(noise_std[j])
            checks["noise_ratio"] = ratio
            if ratio > NOISE_RATIO_MAX:
                reasons.append(f"residual {rms:.3g} N·m is {ratio:.1f} x the noise floor {noise_std[j]:.3g} N·m (> {NOISE_RATIO_MAX:g})")
        else:
            checks["noise_ratio"] = None
        r = residual[:, j]
        r_rms = float(np.sqrt(np.mean(r**2))) if r.size else 0.0
        sigma = float(noise_std[j]) if checks["noise_ratio"] is not None else r_rms
        n_eff = 2.0 * cutoff_hz * duration_s
        if r.size >= 2 * BIAS_BLOCKS and r_rms > 0 and n_eff >= 2 * BIAS_BLOCKS:
            means = np.array([r[a:b].mean() for a, b in zip(edges[:-1], edges[1:])])
            z_block = np.abs(means) / (sigma / np.sqrt(n_eff / BIAS_BLOCKS))
            slope = np.polyfit(t - t.mean(), r, 1)[0]
            z_trend = abs(slope) / (sigma * np.sqrt(12.0 / (n_eff * duration_s**2)))
            worst = int(np.argmax(z_block))
            checks |= {"block_mean_z": float(z_block[worst]), "trend_z": float(z_trend),
                       "block_mean_share": float(np.sqrt(np.mean(means**2)) / r_rms),
                       "trend_share": float(abs(slope) * duration_s / r_rms)}
            if z_block[worst] > BIAS_Z_MAX:
                reasons.append(f"bias: time block {worst + 1} of {BIAS_BLOCKS} has mean {means[worst]:+.3g} N·m, "
                               f"{z_block[worst]:.1f} standard errors (> {BIAS_Z_MAX:g})")
            if z_trend > BIAS_Z_MAX:
                reasons.append(f"trend: {slope * duration_s:+.3g} N·m over the run, {z_trend:.1f} standard errors (> {BIAS_Z_MAX:g})")
        else:
            checks |= {"block_mean_z": None, "trend_z": None, "block_mean_share": None, "trend_share": None}
        for item in bounds.get(j + 1, []):
            reasons.append(f"at a bound: {item}")
        checks["active_constraints"] = bounds.get(j + 1, [])
        out.append({"joint": j + 1, "pass": not reasons, "reasons": reasons or ["within every threshold"], **checks})
    return {"joints": out, "pass": all(r["pass"] for r in out),
            "thresholds": {"noise_ratio_max": NOISE_RATIO_MAX, "bias_z_max": BIAS_Z_MAX, "bias_blocks": BIAS_BLOCKS},
            "independent_samples": 2.0 * cutoff_hz * duration_s,
            "noise_assessed": noise_std is not None,
            "constraints_assessed": active_constraints is not None}
