"""What any linear, time-invariant cabinet model could predict of the KR 300's following error.

Issue 28 asks the closed loop to predict run B's following error e = q_r - q from its reference
alone to rms(predicted - measured) <= 0.3 rms(measured). This measures the ceiling of every model
that maps the reference to the error linearly and time-invariantly (a cascade with feed-forward,
delays and filters, linearised, is one): per joint a two-sided FIR filter of the reference velocity
and acceleration (lags of +-LAG_S, both sides because a logged reference may lag the drives' own
set-point), fitted by ridge least squares on the fit run and applied to the other run. Whatever this
flexible a filter cannot carry from run A to run B (the error's dependence on the load, friction at
standstill and the cabinet's nonlinear logic), no linear cabinet fitted on A carries either.

Run (after ``make real-arm``): ``.venv/bin/python benchmarks/kr300_following_error_bound.py``
(prints one JSON line: per joint the ratio on the fit run and on the predicted run, for each lag span).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
LAGS_S = (0.0, 0.02, 0.12, 0.24)   # the FIR's half span [s]
RIDGE = 1e-3                       # ridge weight relative to the mean diagonal of the normal matrix
EDGE = 80                          # samples dropped at each end (the filters' edge)


def features(df: pd.DataFrame, j: int, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dt = float(np.median(np.diff(df["t"].to_numpy())))
    qr = df[f"qr{j}"].to_numpy()
    vr = np.gradient(qr, dt)
    ar = np.gradient(vr, dt)
    scale = np.sqrt(np.mean(vr ** 2)) / max(np.sqrt(np.mean(ar ** 2)), 1e-12)
    cols = [np.roll(sig, int(lag)) for sig in (vr, ar * scale) for lag in lags] + [np.ones_like(vr)]
    return np.column_stack(cols)[EDGE:-EDGE], df[f"e{j}"].to_numpy()[EDGE:-EDGE]


def ratios(fit: pd.DataFrame, other: pd.DataFrame, half_span_s: float) -> dict:
    dt = float(np.median(np.diff(fit["t"].to_numpy())))
    n = int(round(half_span_s / dt))
    lags = np.arange(-n, n + 1, max(1, n // 20))
    out = {"fit": [], "predicted": []}
    for j in range(1, 7):
        XA, eA = features(fit, j, lags)
        XB, eB = features(other, j, lags)
        normal = XA.T @ XA
        c = np.linalg.solve(normal + RIDGE * np.trace(normal) / normal.shape[0] * np.eye(normal.shape[0]), XA.T @ eA)
        out["fit"].append(round(float(np.sqrt(np.mean((eA - XA @ c) ** 2)) / np.sqrt(np.mean(eA ** 2))), 3))
        out["predicted"].append(round(float(np.sqrt(np.mean((eB - XB @ c) ** 2)) / np.sqrt(np.mean(eB ** 2))), 3))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fit", type=Path, default=ROOT / "artefacts/real_arm/import/fit/run_A.parquet")
    ap.add_argument("--predict", type=Path, default=ROOT / "artefacts/real_arm/import/predict/run_B.parquet")
    args = ap.parse_args()
    fit, other = pd.read_parquet(args.fit), pd.read_parquet(args.predict)
    result = {"fit": args.fit.name, "predict": args.predict.name,
              "following_error_ratio": {f"{s:g} s": ratios(fit, other, s) for s in LAGS_S}}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
