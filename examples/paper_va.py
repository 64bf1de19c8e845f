"""Paper Sec. V.A: local stiffness errors in a floating truss (members 24 and 46).

The analytical model of the free-free 10-bay truss (51 members, 44 DOF) has E24 = 6.0e7 and
E46 = 2.0e7 instead of the nominal 4.0e7; the "measured" data are the first eight modes
(3 rigid + 5 flexible) of the nominal truss at 7 DOF: 3 horizontal and 4 vertical at
distinct nodes drawn at random (seeded: ``SEED``), the paper's rule. Stiffness only
(``mass=False``), parameters A and E. The truth to recover: EA24 -33.3 %, EA46 +100 %.

Runs, side by side:
- ``greedy``: sparse residual-guided selection (our engine; 1-2 parameters per iteration);
- ``sbebe + zoom``: the paper's algorithm with Appendix B zooming (Table 1 sets);
- ``sbebe (no zoom)``: all 102 parameters every iteration (Table 2 comparison, timed).
And the sensor-draw studies, 10 seeded draws of the paper's rule each:
- noise-free, greedy SB-EBE: both members found with EA within 5 % of the truth;
- 1 % shape noise and 0.1 % frequency noise (stds known to the updater), ``method="modal-greedy"``
  with ``weights="std"``: both members are the two largest corrections with the right signs, and
  each estimate lies within 3 standard deviations (first-order covariance) of the truth. SB-EBE
  itself takes the noisy measured components as exact and explains the noise by spurious members
  (0/10 in this study), which is why the noisy study uses the modal-property fit.

Run: ``python examples/paper_va.py [out_dir]``.
"""
import json
import sys
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.gallery import paper_truss

SEED = 0
TRUE_EA = {23: -1.0 / 3.0, 45: 1.0}          # element index -> true relative EA correction


def models():
    truth = paper_truss()
    E = truth.parameters["E"].copy()
    E[23], E[45] = 6.0e7, 2.0e7
    return truth, truth.with_parameters(E=E)


def sensors(seed=SEED, nnodes=22):
    """The paper's rule: 3 x and 4 y displacements at 7 distinct random nodes."""
    nodes = np.random.default_rng(seed).choice(nnodes, 7, replace=False)
    return [(int(n), "ux") for n in nodes[:3]] + [(int(n), "uy") for n in nodes[3:]]


def data_for(truth, seed=SEED, noise=0.0, frequency_noise=0.0):
    return su.ModalData.from_model(truth, modes=range(8), dofs=sensors(seed), noise=noise,
                                   frequency_noise=frequency_noise, seed=seed)


def run(method="greedy", zoom=True, seed=SEED, noise=0.0, frequency_noise=0.0, **kw):
    truth, analytical = models()
    return su.update(analytical, data_for(truth, seed, noise, frequency_noise), parameters=["A", "E"],
                     mass=False, method=method, zoom=zoom, **kw)


def found(res, tol=0.05):
    """Both members are the two largest |EA| corrections and within tol (relative) of the truth."""
    ea = res.effective_changes["EA"]
    top = set(np.argsort(-np.abs(ea))[:2].tolist())
    return top == set(TRUE_EA) and all(abs(ea[k] - v) <= tol * abs(v) for k, v in TRUE_EA.items())


def located(res):
    """Members 24 and 46 are the two largest |EA| corrections, with the right signs."""
    ea = res.effective_changes["EA"]
    top = set(np.argsort(-np.abs(ea))[:2].tolist())
    return top == set(TRUE_EA) and all(np.sign(ea[k]) == np.sign(v) for k, v in TRUE_EA.items())


def z_scores(res):
    """(estimate - truth) / std of the EA changes of the two members (std from the covariance)."""
    sd = res.parameter_std
    s = np.sqrt(sd["E"] ** 2 + sd["A"] ** 2)
    ea = res.effective_changes["EA"]
    return [float((ea[k] - v) / s[k]) if s[k] > 0 else np.inf for k, v in TRUE_EA.items()]


def sensor_study(seeds=range(10), noise=0.0):
    """Noise-free: greedy SB-EBE, success = found(). Noisy: modal-greedy with measured std,
    success = located() and both |z| < 3."""
    out = []
    for s in seeds:
        if noise == 0.0:
            out.append(bool(found(run("greedy", seed=s))))
        else:
            res = run("modal-greedy", seed=s, noise=noise, frequency_noise=0.1 * noise, weights="std", max_iter=30)
            out.append(bool(located(res) and max(abs(z) for z in z_scores(res)) < 3.0))
    return out


def main(out="reports/paper_va", study=True):
    out = Path(out)
    truth_change = np.zeros(51)
    for k, v in TRUE_EA.items():
        truth_change[k] = v
    runs = {"greedy": run("greedy"), "sbebe_zoom": run("sbebe", zoom=True, max_iter=100),
            "sbebe_nozoom": run("sbebe", zoom=False, max_iter=100)}
    summary = {}
    for name, res in runs.items():
        su.report(res, out / name, truth=models()[0],      # the truth model: each quantity gets its own truth
                  title=f"V.A {res.method}")
        ea = res.effective_changes["EA"]
        top = np.argsort(-np.abs(ea))[:4]
        s = res.summary()
        h = res.history[1:]
        summary[name] = {
            "found_24_46": bool(found(res)),
            "largest_EA_changes": {f"member {k + 1}": float(ea[k]) for k in top},
            "max_freq_error_before": s["max_frequency_error_before"],
            "max_freq_error_after": s["max_frequency_error_after"],
            "iterations": res.iterations,
            "max_parameters_per_iteration": max((len(x["corrected"]) for x in h), default=0),
            "parameters_per_iteration_after_3": max((len(x["corrected"]) for x in h[3:]), default=0),
            "seconds_total": res.seconds,
            "seconds_correction_per_iteration": s["seconds_per_phase"]["correction"] / max(res.iterations, 1),
            "seconds_expansion_per_iteration": s["seconds_per_phase"]["expansion"] / max(res.iterations, 1),
        }
    if study:
        for noise in (0.0, 0.01):
            ok = sensor_study(noise=noise)
            summary[f"sensor_study_noise_{noise}"] = {"found": ok, "rate": f"{sum(ok)}/{len(ok)}"}
            print(f"V.A sensor-draw study (greedy, noise {noise:.0%}): both members found in {sum(ok)}/{len(ok)} draws")
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_va.json").write_text(json.dumps(summary, indent=2))
    for name, s in summary.items():
        print(name, json.dumps(s))
    return summary


if __name__ == "__main__":
    main(*sys.argv[1:])
