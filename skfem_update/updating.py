"""The front door: :func:`update` checks its inputs, picks a method and runs it.

The methods live in :mod:`skfem_update.methods` (one module each); what they share is the checked
problem (:mod:`skfem_update.problem`), the parameter space (:mod:`skfem_update.parameters`), the
result (:mod:`skfem_update.result`) and the one status rule (:mod:`skfem_update.status`).
"""
from __future__ import annotations

import warnings
from typing import Any, Mapping, Sequence

import numpy as np

from .correlation import modes_needed
from .data.modal import ModalData, free_rigid_modes
from .methods import greedy, modal, regions, sbebe
from .weights import force_weights
from .model.parametric import MatrixGroup, ParametricModel
from .optimize.selection import bic
from .parameters import ParameterSpace
from .problem import TimeLimit, UpdateProblem, method_options
from .result import UpdateResult, pair_with_model
from .status import STATUSES, UpdateNotConverged

__all__ = ["update", "choose_method", "METHODS", "UpdateResult", "UpdateNotConverged", "ParameterSpace", "STATUSES"]

METHODS = ("auto", "regions", "sbebe", "greedy", "modal", "modal-greedy")

#: from this many element parameters of a continuum mesh on, the region search replaces the
#: candidate-by-candidate refits of "modal-greedy" for data with standard deviations, and from
#: REGIONS_MIN_PARAMETERS_EXACT on those of "greedy" for noise-free / unweighted data (measured:
#: see choose_method)
REGIONS_MIN_PARAMETERS = 100
REGIONS_MIN_PARAMETERS_EXACT = 30
#: cell types on which element parameters form a continuum field (regions of the mesh make sense)
CONTINUUM_CELLS = ("triangle", "quad", "tetra", "hexahedron")
#: at most this many global parameters (matrix parts, one-element groups): a plain fit of all of
#: them ("modal") is determined; element-wise parameters get it only up to FEW_LOCAL_PARAMETERS
#: and a quarter of the measured numbers (else the fit smears a local error over all of them)
FEW_PARAMETERS = 30
FEW_LOCAL_PARAMETERS = 6


def choose_method(model: ParametricModel, data: ModalData, space: ParameterSpace) -> tuple:
    """The method ``update(method="auto")`` runs, and why (a sentence for ``res.method_reason``).

    * one parameter per element of a continuum mesh (triangles, quadrilaterals, tetrahedra,
      hexahedra; element coordinates known) with >= ``REGIONS_MIN_PARAMETERS`` parameters (data
      with standard deviations) or >= ``REGIONS_MIN_PARAMETERS_EXACT`` (noise-free / unweighted
      data), for one name or several (``["E", "rho"]``: every name on every element of the mesh, each a field of
      it): ``"regions"``, whose cost is a few eigen-solutions and Jacobians whatever the count.
      Below that count the candidate-by-candidate selections are affordable and exact.
    * few global parameters (<= 30 substructure factors of matrices from another code, springs)
      or very few element parameters (<= 6 and <= a quarter of the measured numbers): ``"modal"``,
      a fit of frequencies and sensor shapes of all of them, weighted "frequencies first"
      (:func:`skfem_update.weights.default_modal_weighting`) unless weights are given; when it stops
      short of what the data determine the sparse selection runs too (:func:`_sparse_after_modal`);
    * otherwise (skeletal structures, matrix parts, small meshes): ``"modal-greedy"`` when the
      data carry standard deviations (noisy shapes: the modal-property misfit is whitened, BIC
      stop), else ``"greedy"`` (sparse SB-EBE selection with refits; exact for noise-free data).

    Why each branch, measured (``benchmarks/bench_method_choice.py``: P1 plates, 6 exact modes at 38
    sensors, E -40 % in 2-9 elements; a tet beam of 576 elements; 2 cores at load ~5): at 56 elements
    (3 soft) the region search stops at 1.0e3x on the largest frequency error where greedy is exact
    (2.6e12x, 2.6 s against 0.6 s); from 126 elements on both reach the truth (-40.0 %, >= 2.5e6x) and
    the region search is 2.4-23x faster (126: 4.0 s / 9.7 s, 560: 1.0 s / 22.6 s); on the 576-tet
    beam (15 soft) greedy took 177 s for 3.1x, the region search 4.4 s for 34x. Hence 100. With the
    region search's element finish the noise-free small cases reach the floor too (same benchmark,
    load 3: 30 elements regions 0.1 s / greedy 0.5 s, 56: 0.3 s / 0.6 s, 126: 1.7 s / 3.7 s, all
    ``converged`` at -40.0 %; ``heldout_probes.py hex``: a 32-cell Hex2 block 16.5 s against 110 s,
    both exact), hence 30 for noise-free / unweighted data. With noise the whitened BIC selection
    of "modal-greedy" stays below 100: on the noisy Hex2 block it kept share 1.00 where the region
    search kept 0.50. Several
    fields (``benchmarks/heldout_probes.py mass-errors | two-types``, a 256-triangle P1 plate, 512
    parameters, E and rho patches, load 10-17): the region search located the same errors (13 of
    14 right against 14 of 14, the other one honest) at CPU median 2.0 s against 10.8 s (one wrong
    field) and 21.5 s against 35.2 s (two); the selections refit one candidate of 2 x n at a time,
    which at 2e4 triangles (4e4 candidates) is out of reach, where the region search located an E
    and a rho patch in 151 s (``benchmarks/bench_fields.py``, docs/notes/fields.md). A
    skeletal structure has no regions of the mesh (members are lines), so its element parameters
    stay with the selections, which are exact there (V.A, V.D: 10/10 sensor draws). The "modal"
    thresholds: the SMU bridge (17 substructure factors, real data) and the shear frames.
    """
    n = space.size
    with_std = data.shape_std is not None and data.frequency_std is not None
    least = REGIONS_MIN_PARAMETERS if with_std else REGIONS_MIN_PARAMETERS_EXACT
    if n >= least and _continuum_field(model, space):
        fields = f" ({len(space.names)} fields: {', '.join(space.names)})" if len(space.names) > 1 else ""
        which = "data with standard deviations" if with_std else "noise-free or unweighted data"
        return "regions", (f"{n} element parameters of a {model.cell_type} mesh{fields} (>= {least} for "
                           f"{which}): region localization from one linearization per step")
    n_eq = int(np.sum(data.frequencies_hz > 0)) * (1 + data.n_measured)
    global_only = all(isinstance(model.groups[gi], MatrixGroup) or model.groups[gi].nelements == 1
                      for _, gi, _, _ in space.blocks)
    if (global_only and n <= FEW_PARAMETERS) or n <= min(FEW_LOCAL_PARAMETERS, n_eq // 4):
        return "modal", (f"{n} {'global ' if global_only else ''}parameters for {n_eq} measured numbers: fit of "
                         "frequencies and shapes of all of them")
    if with_std:
        return "modal-greedy", f"{n} parameters, data with standard deviations: sparse modal-property fit"
    return "greedy", f"{n} parameters, noise-free or unweighted data: sparse SB-EBE selection"


def _continuum_field(model: ParametricModel, space: ParameterSpace) -> bool:
    """Every block one parameter per element of the main group of a mesh of continuum cells (one
    field, ``["E"]``, or several of the same mesh, ``["E", "rho"]``)."""
    return (model.cells is not None and model.points is not None and model.cell_type in CONTINUUM_CELLS
            and all(gi == 0 and np.array_equal(els, np.arange(model.nelements)) for _, gi, _, els in space.blocks))


def update(model: ParametricModel, data: ModalData, parameters: Sequence[str] = ("E", "A"), mass: bool = False,
           zoom: bool = True, max_iter: int = 50, bounds: Any = None, *, method: str = "auto", weights: Any = None,
           elements: Mapping | None = None, options: Any = None, strict: bool = False,
           progress: bool | None = None, scheduler: Any = None, max_seconds: float | None = None,
           truth_shapes: np.ndarray | None = None) -> UpdateResult:
    """Update ``model`` so that it reproduces the measured modes ``data``.

    Parameters
    ----------
    model : ParametricModel
        The analytical model (never modified).
    data : ModalData
        Measured frequencies and shapes at sensors.
    parameters : sequence of str
        Parameter names to correct (e.g. ``["E", "A"]``); every element of each is a candidate.
    mass : bool
        False: stiffness only, M stays analytical (paper Sec. II). True: parameters entering M
        are corrected there too (Sec. III, d = s - w^2 t).
    zoom : bool
        With ``method="sbebe"``: correct only the parameters picked by the modal force
        residuals (Eq. 28-31, Appendix B thresholds). Read by "sbebe" only.
    max_iter : int
        Iterations of the loop ("sbebe", "modal"), Gauss-Newton iterations per refit ("greedy",
        "modal-greedy": a selection of several terms runs several refits); not read by "regions"
        (said when given: its search is bounded by ``max_terms`` and its budget).
    bounds : (lo, hi) or {name: (lo, hi)}
        Bounds on the relative change x = p / p0 - 1 (default lo = -1: p >= 0; hi = 9, p <= 10 p0,
        for element properties, :data:`skfem_update.parameters.DEFAULT_UPPER`, said in
        ``res.status_reason`` when a parameter ends on it; None opens a side).
    method : "auto" | "regions" | "sbebe" | "greedy" | "modal" | "modal-greedy"
        "auto" (default) picks by model size, parameter count and data noise (:func:`choose_method`;
        ``res.method`` says which ran and ``res.method_reason`` why). "regions": localization of
        compact regions from one linearization (:mod:`skfem_update.methods.regions`), for continua
        with one parameter per element. "sbebe": the paper's loop (:mod:`skfem_update.methods.sbebe`).
        "greedy": sparse residual-guided selection with nonlinear refits
        (:mod:`skfem_update.methods.greedy`). "modal": a fit of the modal properties themselves
        (frequencies and sensor shapes; :mod:`skfem_update.methods.modal`), for few global parameters
        and real data; "modal-greedy" that fit with sparse selection (localized errors in noisy data).
    weights : None | "relative" | "none" | array (r,) | "std"
        Mode weights. Modal force residuals ("sbebe", "greedy"): None is "none" when "auto" chose
        "greedy", else "relative" (mode i divided by max(w_i^2, w_ref^2): its relative eigenvalue
        error). Modal-property fits: "std" whitens with the measured standard deviations. The
        modal-property fits and the region search read no other weights (a warning says so, and
        every measured mode is fitted); "std" without standard deviations, or with "sbebe" /
        "greedy", is a ValueError.
    elements : {name: element indices}, optional
        Restrict the candidate elements of a parameter.
    options : dict or options dataclass, optional
        What only one method reads (:mod:`skfem_update.problem`: ``SbebeOptions``, ``GreedyOptions``,
        ``ModalOptions``, ``RegionsOptions``), e.g. ``{"shrink": 0.5, "max_terms": 4}``. Unknown names
        are errors; names the method that runs does not read are reported in a warning.
    strict : bool
        Raise :class:`UpdateNotConverged` (with the partial result) when ``res.status`` is not
        "converged" instead of returning it.
    progress : bool, optional
        Show a tqdm progress bar (None: only when stderr is a terminal).
    scheduler : None, str or dask.distributed.Client
        Where the per-mode and per-candidate work of every method runs (the expansions of Eq. 15,
        the Nelson adjoints of the exact Jacobians, the candidate refits; :mod:`skfem_update.parallel`
        lists what each method sends and what moves): None in-process; "threads" | "processes" |
        "sync" dask's local schedulers; a ``dask.distributed.Client`` or its address
        (:func:`skfem_update.parallel.map_tasks`). What stays in process is said in a warning.
    max_seconds : float, optional
        Wall-clock budget: the best result so far is returned with status "time_limit".
    truth_shapes : (ndofs, r), optional
        For checking only: truth mode shapes on the model's free DOF, stored on the result for
        :meth:`UpdateResult.expansion_error`. Never used by the updater.

    Returns
    -------
    UpdateResult
    """
    problem, fweights = _prepare(model, data, parameters, mass, max_iter, bounds, method, weights, elements, options,
                                 strict, progress, scheduler, max_seconds, truth_shapes)
    try:
        return _say_default_upper(_dispatch(problem, fweights, zoom), problem.space, bounds)
    finally:
        # the factorization the eigen-solver kept for the Jacobians (3D meshes) is the update's:
        # free it rather than leave it on the caller's model
        kept = getattr(model, "eigen_state", None)
        state = kept(create=False) if callable(kept) else None
        if state is not None:
            state.release()


def _say_default_upper(res: UpdateResult, ps: ParameterSpace, bounds: Any) -> UpdateResult:
    """The parameters that ended on the default upper bound, said in the status reason and the
    message (the bound is active: the data would take them further, which no element property
    should go; a modelling error or a parameter the data do not see)."""
    from .parameters import DEFAULT_UPPER

    x = getattr(res, "x", None)
    at = ps.at_default_upper(x, bounds) if x is not None and np.size(x) == ps.size else []
    if at:
        labels = ", ".join(at[:6]) + (f" and {len(at) - 6} more" if len(at) > 6 else "")
        words = (f"{labels} ended on the default upper bound (x {1 + DEFAULT_UPPER:g} the start value): the data "
                 "would take them further, beyond what an element property should change (a modelling error, or "
                 "parameters the data do not see); bounds= sets another bound")
        res.status_reason = f"{res.status_reason}; {words}" if res.status_reason else words
        res.message = f"{res.message}; {words}" if res.message else words
        res.cost = dict(res.cost, at_default_upper_bound=len(at))
    return res


def _dispatch(problem, fweights, zoom):
    """The chosen method's run."""
    if problem.method == "regions":
        return regions.run(problem)
    if problem.method in ("modal", "modal-greedy"):
        res = modal.run(problem)
        if problem.auto and problem.method == "modal" and _short_of_fit(res, ("stalled", "max_iter")) and \
                not problem.limit.expired():
            res = _sparse_after_modal(problem, res)
        return res
    if problem.method == "sbebe":
        return sbebe.run(problem, fweights, zoom)
    res = greedy.run(problem, fweights)
    if problem.auto and _not_at_floor(res) and not problem.limit.expired():
        res = _noisy_without_std(problem, res)
    return res


def _sparse_after_modal(problem, res_modal):
    """The fit of all few global parameters ("modal", weighted frequencies first) stopped short of
    what the data determine: the sparse selection ("modal-greedy" with standard deviations, else
    "greedy") runs too and is returned when it reaches that level (status ``converged``), its
    ``method_reason`` saying so. With more parameters than measured frequencies the frequencies
    leave a valley the light shape weight does not close: on a plate given as 8 zone matrices
    (``benchmarks/heldout_round7.py front-doors``) the fit of all of them stopped with every zone
    moved, where the selection found the one zone exactly."""
    import dataclasses

    sparse = "modal-greedy" if problem.data.shape_std is not None and problem.data.frequency_std is not None \
        else "greedy"
    why = (f"{problem.why}; the fit of all of them ended {res_modal.status!r} short of what the data determine, so "
           f"the sparse selection ({sparse!r}) ran too and reached it")
    opts, _ = method_options(sparse, None)
    alt_problem = dataclasses.replace(problem, method=sparse, why=why, options=opts, weights_arg="none")
    try:
        alt = (modal.run(alt_problem) if sparse == "modal-greedy"
               else greedy.run(alt_problem, force_weights(problem.data, "none")))
    except (np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        res_modal.method_reason += f"; the sparse selection tried after it failed ({type(e).__name__}: {e})"
        return res_modal
    if alt.status != "converged":
        return res_modal
    if isinstance(alt.cost, dict) and isinstance(res_modal.cost, dict):
        for k in ("factorizations", "eigensolutions"):
            if k in res_modal.cost:
                alt.cost[f"other_run_{k}"] = int(res_modal.cost[k])
    return alt


#: greedy statuses after which "auto" takes the data for noisy (they were fitted short of the floor).
#: A selection that lost its way (a measured mode left with no partner in the updated model) is
#: ``worse_than_start``; after it, and after ``model_cannot_fit``, the modal-property fit may still
#: reach the data, and where the model truly cannot fit them, it is not kept (its BIC is not smaller)
NOT_AT_FLOOR = ("stalled", "max_iter", "worse_than_start", "model_cannot_fit")


def _short_of_fit(res, statuses: tuple) -> bool:
    """A status of ``statuses``, or ``not_identifiable`` short of the fit level (a stop short of it over
    changes the data cannot fix is named ``not_identifiable`` first, :func:`skfem_update.status.finalize`)."""
    c = res.cost if isinstance(res.cost, dict) else {}
    reached = bool(c.get("fit_after", np.nan) <= c.get("fit_threshold", np.nan))
    return res.status in statuses or (res.status == "not_identifiable" and not reached)


def _not_at_floor(res) -> bool:
    """A status of :data:`NOT_AT_FLOOR`, or ``not_identifiable`` short of the fit level."""
    return _short_of_fit(res, NOT_AT_FLOOR)


def _noisy_without_std(problem, res_greedy):
    """Data without standard deviations that the sparse SB-EBE selection cannot fit to the noise-free
    floor carry noise (or the model cannot fit them). The expansion of noisy shapes from a few
    sensors amplifies the noise, and the modal force residual then chases it; the sparse fit of the
    modal properties with the noise variance estimated from the residual (BIC N ln(RSS/N) + k ln N)
    is the method for noisy data. Both results are compared by that BIC on the paired frequency and
    shape residuals of the updated models (the one yardstick both share); the modal fit is returned
    when it changed the model, is not worse than the start and has the smaller BIC, its
    ``method_reason`` saying so. Measured (``benchmarks/heldout_skeletal.py ... 2``: noisy portal
    frames and trusses, 8 sensors, no std): greedy located 1/10 and 5/10, the modal fit 8/10 and 9/10."""
    import dataclasses

    from .status import _paired_residual

    why = (f"{problem.why}; greedy ended {res_greedy.status!r} short of the noise-free floor: the data carry "
           "noise (no standard deviations given) or the model cannot fit them, so the sparse modal-property fit "
           "ran too, the noise variance estimated from the residual, and had the smaller BIC")
    opts, _ = method_options("modal-greedy", None)
    from scipy.linalg import LinAlgWarning

    try:
        with warnings.catch_warnings():
            # an ill-conditioned Nelson solve (a mechanism forming as a member goes to its bound)
            # gives derivatives that cannot be trusted: the alternative fit is then abandoned
            warnings.simplefilter("error", LinAlgWarning)
            alt = modal.run(dataclasses.replace(problem, method="modal-greedy", why=why, options=opts))
    except (LinAlgWarning, np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        res_greedy.method_reason += f"; the modal-property fit tried after it failed ({type(e).__name__}: {e})"
        return res_greedy

    def bic_of(res):
        r = _paired_residual(res.after, problem.data)
        if np.any(np.isnan(r)):
            return np.inf
        k = int(np.count_nonzero(np.abs(res.x) > 1e-9))
        return bic(max(float(r @ r), 1e-300), r.size, k)

    changed = np.count_nonzero(np.abs(alt.x) > 1e-9) > 0
    better = changed and alt.status != "worse_than_start" and bic_of(alt) < bic_of(res_greedy)
    kept, other = (alt, res_greedy) if better else (res_greedy, alt)
    if isinstance(kept.cost, dict) and isinstance(other.cost, dict):
        # the user waited for both runs: the other one's factorizations and eigen-solutions are stated
        for k in ("factorizations", "eigensolutions"):
            if k in other.cost:
                kept.cost[f"other_run_{k}"] = int(other.cost[k])
    return kept


def _half_std(data: ModalData, weights: Any) -> str:
    """Words for data with one kind of standard deviation only (shape or frequency), or "": the chi2
    test of the status and the choice of a whitened method need both, so the given ones would
    otherwise be dropped without a word."""
    given = [k for k in ("shape_std", "frequency_std") if getattr(data, k) is not None]
    if len(given) != 1:
        return ""
    other = "frequency_std" if given[0] == "shape_std" else "shape_std"
    used = ("they weight the fit (weights='std')" if isinstance(weights, str) and weights == "std"
            else "they are not used (weights='std' weights the fit by them)")
    example = "0.1 % of each frequency" if other == "frequency_std" else "1 % of each mode's largest entry"
    return (f"the data give {given[0]} without {other}: the chi2 test of the status and the whitened methods need "
            f"both, so the fit is judged as unweighted data and {used}; give {other} too (e.g. {example})")


def _zero_std_entries(data: ModalData) -> str:
    """Words when some (not all) shape standard deviations of a flexible mode are 0, or "": a 0 is read
    as "exact" and floored (``weights.shape_std_floored``, 0.1 x the mode's median std), which gives
    that entry 100 x the chi2 weight of a typical one. Right for a normalization reference (exact
    by construction), wrong for a measured value whose std is unknown: said, not changed."""
    if data.shape_std is None:
        return ""
    flex = np.asarray(data.frequencies_hz) > 0
    z = (np.asarray(data.shape_std) == 0) & flex[None, :]
    if not z.any():
        return ""
    rows, modes = np.nonzero(z)
    where = ", ".join(f"{data.dofs[i]} in {data.names[j]}" for i, j in list(zip(rows, modes))[:4])
    more = f" and {rows.size - 4} more" if rows.size > 4 else ""
    n = f"{rows.size} entr{'y' if rows.size == 1 else 'ies'}"
    return (f"shape_std is 0 at {n} ({where}{more}): each is weighted as exact up to 0.1 x its "
            "mode's median std (100 x a typical entry's chi2 weight); right for a normalization reference, "
            "not for a measured value: give its std")


def _check_std_weights(data: ModalData, weights: Any, method: str, auto: bool) -> None:
    """``weights="std"`` that nothing can honour is a ValueError saying why: data without standard
    deviations, or a method that fits modal force residuals (which the std do not weight)."""
    if not (isinstance(weights, str) and weights == "std"):
        return
    if data.shape_std is None and data.frequency_std is None:
        raise ValueError("weights='std' whitens the fit by the measured standard deviations, but the data give "
                         "neither shape_std nor frequency_std: give them (ModalData(..., shape_std=..., "
                         "frequency_std=...)) or leave weights=None")
    if method in ("sbebe", "greedy"):
        by = "chosen by auto: the data give only one kind of standard deviation" if auto else "chosen by the caller"
        raise ValueError(f"weights='std' whitens the modal-property fits ('modal', 'modal-greedy'); method {method!r} "
                         f"({by}) fits modal force residuals, weighted by 'relative', 'none' or a per-mode array: "
                         "give one of those, or method='modal-greedy' (with shape_std and frequency_std)")


def _weights_not_read(weights: Any, method: str, auto: bool) -> str:
    """Words for ``weights`` given as 'relative', 'none' or a per-mode array to a method that does not
    read them (the modal-property fits and the region search weight by the standard deviations or
    their own default), or "": a mode given weight 0 would otherwise still be fitted without a word."""
    if weights is None or method in ("sbebe", "greedy") or (isinstance(weights, str) and weights == "std"):
        return ""
    what = f"weights={weights!r}" if isinstance(weights, str) else "per-mode weights"
    return (f"{what} weight the modal force residuals of 'sbebe' and 'greedy'; method {method!r}"
            f"{' (chosen by auto)' if auto else ''} does not read them (it weights frequencies and shapes by the "
            "standard deviations, or by its default): every measured mode is fitted; to leave a mode out, give "
            "data.select([...]) without it")


def _max_iter_not_read(max_iter: int, method: str, auto: bool) -> str:
    """Words for a ``max_iter`` other than the default given to "regions", or "": the region search
    counts regions and a budget of eigen-solutions and Jacobians, not iterations, so the limit would
    otherwise be dropped without a word."""
    if method != "regions" or max_iter == 50:
        return ""
    return (f"max_iter={max_iter} is not read by method 'regions'{' (chosen by auto)' if auto else ''}: the region "
            "search is bounded by its number of regions (options={'max_terms': ...}) and its budget of "
            "eigen-solutions and Jacobians; max_seconds= caps its time")


def _prepare(model, data, parameters, mass, max_iter, bounds, method, weights, elements, options, strict, progress,
             scheduler, max_seconds, truth_shapes) -> tuple:
    """(the checked :class:`UpdateProblem`, the modal force weights): every input checked before any
    work is done."""
    limit = TimeLimit(max_seconds)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if not isinstance(data, ModalData):
        raise ValueError("data must be a ModalData")
    if not isinstance(model, ParametricModel):
        raise ValueError(f"model must be a ParametricModel, got {type(model).__name__}")
    method_options("sbebe", options)             # unknown names and invalid values first
    data = data.labelled(model)       # integer sensor DOF -> (node, dof) labels of *this* model, once
    ps = ParameterSpace(model, [parameters] if isinstance(parameters, str) else list(parameters), elements)
    auto = method == "auto"
    method, why = choose_method(model, data, ps) if auto else (method, "chosen by the caller")
    _check_std_weights(data, weights, method, auto)
    half = _half_std(data, weights)
    if half:
        warnings.warn(half, stacklevel=3)
        why += f"; {half}"
    zero = _zero_std_entries(data)
    if zero:
        warnings.warn(zero, stacklevel=3)
        why += f"; {zero}"
    unread = _weights_not_read(weights, method, auto) or _max_iter_not_read(max_iter, method, auto)
    if unread:
        warnings.warn(unread, stacklevel=3)
        why += f"; {unread}"
    opts, unread = method_options(method, options)
    if unread:
        warnings.warn(f"options {unread} are not read by method {method!r}" + (" (chosen by auto)" if auto else ""),
                      stacklevel=3)
    if not mass:
        only_m = [nm for nm in ps.names if model.enters(nm) == frozenset({"M"})]
        if only_m:
            raise ValueError(f"parameters {only_m} enter only M; they need mass=True")
    rows = data.resolve(model)
    lo, hi = ps.bounds(bounds)
    _check_frequency_range(model, data)
    if weights is None:
        weights = "none" if auto and method == "greedy" else "relative"
    fweights = force_weights(data, "relative" if method in ("modal", "modal-greedy", "regions") else weights)
    _check_data_against(model, data, fweights)
    before = pair_with_model(model, data, rows, strict=True)
    _warn_mechanism(model, data, before)
    findings = tuple(said for said in (_common_scale(data, before), _mixed_row_units(model, data, rows, before))
                     if said)
    for said in findings:
        warnings.warn(said, stacklevel=3)
        why += f"; {said}"
    if before.unpaired:
        warnings.warn(f"measured modes {[data.names[i] for i in before.unpaired]} pair with no analytical mode "
                      f"(MAC < 0.3 at the sensors); they are still used for updating", stacklevel=3)
    problem = UpdateProblem(model=model, data=data, space=ps, rows=rows, lo=lo, hi=hi, mass=mass, before=before,
                            method=method, why=why, auto=auto, weights_arg=weights, options=opts, max_iter=max_iter,
                            strict=strict, progress=progress, scheduler=scheduler, truth_shapes=truth_shapes,
                            limit=limit, findings=findings)
    return problem, fweights


def _warn_mechanism(model, data, before) -> None:
    """A model with more zero-frequency modes than the data's rigid-body modes has a mechanism the
    data do not show: said up front (the status says it again if the fit cannot reach the data)."""
    f = before.model_frequencies
    if f is None or not f.size:
        return
    n_zero = int(np.sum(f < 1e-6 * max(1.0, float(np.max(f)))))
    n_rigid = int(np.sum(data.frequencies_hz == 0))
    if n_zero > n_rigid and n_zero > free_rigid_modes(model):
        warnings.warn(f"the model has {n_zero} zero-frequency modes and the data {n_rigid} rigid-body modes: a "
                      "mechanism (an unsupported part or a missing connection)", stacklevel=4)


def _check_data_against(model, data, weights):
    """Data that cannot be fitted by this model are ValueErrors naming the problem."""
    if data.n_modes > model.ndofs:
        raise ValueError(f"{data.n_modes} measured modes but the model has only {model.ndofs} free DOF")
    if data.n_modes > model.n_finite_modes:
        raise ValueError(f"{data.n_modes} measured modes but the model has only {model.n_finite_modes} finite modes "
                         f"(free DOF that carry mass; {model.ndofs - model.n_finite_modes} DOF have none)")
    if not np.any(data.frequencies_hz > 0):
        raise ValueError("every measured frequency is 0 Hz: rigid-body modes carry no information on "
                         "stiffness or mass")
    if isinstance(weights, np.ndarray) and not np.any(weights > 0):
        raise ValueError("all mode weights are 0: nothing would be fitted")
    _check_duplicated_modes(data)


def _check_duplicated_modes(data, ftol: float = 1e-3, mac_min: float = 0.999):
    """The same measured mode given twice cannot be fitted by two model modes: a ValueError naming the
    pair. Without standard deviations: frequencies within ``ftol`` relative and shapes with MAC above
    ``mac_min``. With them, two takes of one mode differ by their noise, which can exceed those fixed
    limits (0.1 % frequency noise puts two takes up to ~0.4 % apart): the pair is also the same mode when
    the frequencies agree within 4 combined standard deviations and the shapes, one scaled onto the
    other, within their noise (whitened chi2 below its 99.9 % point), at MAC >= 0.99."""
    from .correlation import mac

    f = data.frequencies_hz
    flex = np.flatnonzero(f > 0)
    if flex.size < 2 or data.n_measured < 2:
        return
    M = mac(data.shapes[:, flex], data.shapes[:, flex])
    for a in range(flex.size):
        for b in range(a + 1, flex.size):
            i, j = flex[a], flex[b]
            close = abs(f[i] - f[j]) <= ftol * max(f[i], f[j]) and M[a, b] >= mac_min
            if close or (M[a, b] >= 0.99 and _takes_within_noise(data, i, j)):
                why = "" if close else ", equal within their standard deviations"
                raise ValueError(f"measured modes {data.names[i]!r} and {data.names[j]!r} are the same mode "
                                 f"({f[i]:.6g} Hz and {f[j]:.6g} Hz, MAC {M[a, b]:.4f}{why}): give each mode once")


def _takes_within_noise(data, i: int, j: int) -> bool:
    """Modes ``i`` and ``j`` equal within the data's standard deviations (False without them)."""
    from scipy.stats import chi2

    fs, ss = data.frequency_std, data.shape_std
    if fs is None or ss is None or not (fs[i] > 0 and fs[j] > 0):
        return False
    f = data.frequencies_hz
    if abs(f[i] - f[j]) > 4.0 * np.hypot(fs[i], fs[j]):
        return False
    a, b = np.real(data.shapes[:, i]), np.real(data.shapes[:, j])
    c = float(a @ b) / max(float(b @ b), 1e-300)
    var = ss[:, i] ** 2 + c ** 2 * ss[:, j] ** 2
    ok = var > 0
    if np.count_nonzero(ok) < 2:
        return False
    x2 = float(np.sum((a - c * b)[ok] ** 2 / var[ok]))
    return x2 <= float(chi2.ppf(0.999, np.count_nonzero(ok) - 1))


def _common_scale(data, before, far: float = 2.0, spread: float = 0.1) -> str:
    """Words when most paired measured frequencies (at least two, and half of the pairs) are one
    common factor (>= ``far`` or <= 1 / ``far``, within ``spread`` of their median) away from the
    model's: a factor that large and that uniform is a units mismatch (rad/s given as Hz, kHz, a model
    in other units) far more often than a model error, and fitting it needs every stiffness or mass
    scaled by its square. (Half, not all: a mismatch that large also makes the MAC pairing of some
    modes fall on far-away model modes.) '' otherwise."""
    fm, fa = np.asarray(data.frequencies_hz, float), np.asarray(before.frequencies, float)
    ok = (fm > 0) & np.isfinite(fa) & (fa > 0)
    r = fm[ok] / fa[ok] if np.any(ok) else np.zeros(0)
    if r.size < 2:
        return ""
    close = r[np.abs(r / np.median(r) - 1.0) <= spread]
    c = float(np.exp(np.mean(np.log(close)))) if close.size else 1.0
    if close.size < max(2, 0.5 * r.size) or 1.0 / far < c < far:
        return ""
    hint = ""
    for v, what in ((2 * np.pi, "2 pi: rad/s given as Hz?"), (1 / (2 * np.pi), "1 / (2 pi): Hz given as rad/s?"),
                    (1e3, "1000: kHz, or a model in other units?"), (1e-3, "1 / 1000: a model in other units?")):
        if abs(c / v - 1) <= spread:
            hint = f" ({what})"
    return (f"{close.size} of the {r.size} paired measured frequencies are {c:.4g} x their model modes' (within "
            f"{100 * spread:g} % of each other){hint}: a common factor this large is a units mismatch more often "
            f"than a model error; fitting it needs every stiffness x {c * c:.4g} or every mass / {c * c:.4g}: check "
            "the units of the data and of the model")


ROTATIONS = frozenset({"rx", "ry", "rz"})


def _mixed_row_units(model, data, rows, before, far: float = 3.0, agree: float = 0.2) -> str:
    """Words when the measured shapes' rotation rows carry another unit than their translation rows
    (degrees for radians, translations in mm beside rotations in rad): for each measured mode the model
    mode that fits it best with one scale per kind of row gives the ratio of the two scales; when at
    least two modes (and half of them) agree on one ratio >= ``far`` or <= 1 / ``far`` within ``agree``
    and that common ratio fits the shapes better than 1, say so. No single scale per mode undoes such a
    mismatch, so the update cannot fit the shapes. '' otherwise (also without both kinds of row)."""
    rot = np.array([str(d[1]) in ROTATIONS for d in data.dofs])
    ok = rows >= 0
    if np.count_nonzero(rot & ok) < 1 or np.count_nonzero(~rot & ok) < 2 or before.model_frequencies.size == 0:
        return ""
    try:
        _, V = model.modes(before.model_frequencies.size)
    except (np.linalg.LinAlgError, ValueError, RuntimeError):
        return ""
    A = np.where(ok[:, None], V[np.maximum(rows, 0)], 0.0)
    B = np.real(np.asarray(data.shapes, float))
    q, gain = [], []
    for i in np.flatnonzero(data.frequencies_hz > 0):
        best = min((_two_scale_fit(A[:, j], B[:, i], rot) for j in range(A.shape[1])), key=lambda t: t[0])
        if np.isfinite(best[1]):
            q.append(best[1])
            gain.append(best[2])
    if len(q) < 2:
        return ""
    q = np.asarray(q)
    med = float(np.median(np.abs(q)))
    close = np.abs(np.abs(q) / max(med, 1e-300) - 1.0) <= agree
    if close.sum() < max(2, 0.5 * q.size) or 1.0 / far < med < far or np.median(np.asarray(gain)[close]) < 2.0:
        return ""
    hint = ""
    for v, what in ((180 / np.pi, "rotations in degrees?"), (1e-3, "translations in mm?"),
                    (np.pi / 180, "translations in degrees of rotation units?"), (1e3, "rotations in mrad?")):
        if abs(med / v - 1.0) <= agree:
            hint = f" ({what})"
    return (f"the rotation rows of the measured shapes are {med:.4g} x the model's relative to the translation "
            f"rows in {int(close.sum())} of {q.size} modes{hint}: the rows mix units, which no scale per mode "
            "undoes; give every row in one unit system (m and rad)")


def _two_scale_fit(a, b, rot):
    """(relative residual of ``b`` ~ c_t a on translation rows and c_r a on rotation rows, c_r / c_t,
    residual with c_r = c_t over that with two scales) for one model mode ``a``."""
    nb = max(float(np.linalg.norm(b)), 1e-300)
    c = []
    for g in (~rot, rot):
        den = float(a[g] @ a[g])
        c.append(float(a[g] @ b[g]) / den if den > 1e-300 else np.nan)
    if not (np.isfinite(c[0]) and np.isfinite(c[1])) or abs(c[0]) < 1e-300:
        return np.inf, np.nan, 0.0
    r2 = np.linalg.norm(b - np.where(rot, c[1], c[0]) * a) / nb
    c1 = float(a @ b) / max(float(a @ a), 1e-300)
    r1 = np.linalg.norm(b - c1 * a) / nb
    return float(r2), c[1] / c[0], float(r1 / max(r2, 1e-12))


def _check_frequency_range(model, data, decades: float = 3.0):
    """A measured frequency three decades above every computed mode of the model pairs with nothing
    the update could reach: a units error (rad/s for Hz, kHz) or a corrupted value."""
    k = modes_needed(data.n_modes, model.n_finite_modes)
    try:
        f, _ = model.modes(k)
    except (np.linalg.LinAlgError, ValueError, RuntimeError):
        return
    top = float(np.max(f))
    bad = np.flatnonzero(data.frequencies_hz > 10.0 ** decades * max(top, 1e-300))
    if top > 0 and bad.size:
        raise ValueError(f"measured frequencies {data.frequencies_hz[bad].tolist()} Hz "
                         f"({[data.names[i] for i in bad]}) "
                         f"are more than {10 ** decades:g} x the model's highest computed mode ({top:.4g} Hz, "
                         f"mode {k}): they pair with nothing (units? Hz, not rad/s)")
