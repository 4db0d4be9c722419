"""The selection study: every candidate, every check, every joint, every cycle; ranking and notes.

:func:`select` evaluates the checks of all candidates on each duty cycle, takes the worst case
over the cycles check by check, ranks the candidates of each joint (:func:`rank`) and returns a
:class:`SelectionResult` with the notes on what was assumed or skipped.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ..criteria import criteria_for, worst
from ..errors import InputError
from .catalog import Catalog, CandidateSet, candidates, load_catalog
from .checks import (CHECKS, FAIL, FEASIBLE, NA, REJECTED, SKIP, UNVERIFIED, VERDICTS, _load_features,
                     assumption_notes, missing_keys, pick_assumptions)
from .decision import VariantGroups, decision_entry, joint_verdicts, objective_note, rating_ratio, variant_groups
from .loads import DutyCycle, JointLoad, duty_cycle, joint_loads, load_model
from .options import OBJECTIVES, SizingOptions
from .runner import _chunks, _Progress, _Runner


@dataclass(frozen=True)
class CycleEvaluation:
    """Every check of every candidate on one duty cycle.

    Attributes
    ----------
    load : JointLoad
    checks : dict of ndarray, shape (C, 3)
        As returned by :func:`evaluate_chunk`.
    """

    load: JointLoad
    checks: dict

    @property
    def cycle(self) -> DutyCycle:
        return self.load.cycle


@dataclass(frozen=True)
class JointRanking:
    """The candidates of one joint in ranked order.

    Attributes
    ----------
    joint : int
        0-based.
    order : ndarray of int, shape (C,)
        Feasible candidates by the objective, then unverified ones (same order), then rejected
        ones (closest to passing first).
    verdict : ndarray of int, shape (C,)
        :data:`FEASIBLE`, :data:`UNVERIFIED` or :data:`REJECTED` per candidate.
    min_margin : ndarray, shape (C,)
        Smallest margin over the checks that ran (NaN if none ran).
    """

    joint: int
    order: np.ndarray
    verdict: np.ndarray
    min_margin: np.ndarray

    @property
    def n_feasible(self) -> int:
        return int(np.sum(self.verdict == FEASIBLE))

    @property
    def n_unverified(self) -> int:
        return int(np.sum(self.verdict == UNVERIFIED))

    @property
    def n_rejected(self) -> int:
        return int(np.sum(self.verdict == REJECTED))

    @property
    def best(self) -> int | None:
        """The top feasible candidate, or None."""
        return int(self.order[0]) if self.n_feasible else None


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of a selection study.

    Attributes
    ----------
    success : bool
        True when every joint has at least one feasible (fully checked) candidate.
    message : str
    catalog : Catalog
    candidates : CandidateSet
    options : SizingOptions
    evaluations : tuple of CycleEvaluation
        One per duty cycle.
    checks : dict of ndarray, shape (C, 3)
        Worst case over the cycles: ``<check>.value/.limit/.margin/.status`` and
        ``<check>.cycle`` (index of the binding cycle), ``winding_max_C``.
    rankings : tuple of 3 JointRanking
    notes : tuple of str
        What was assumed or skipped.
    backend : str
    elapsed_s : float
    codesign : CodesignResult or None
    verdicts : tuple of 3 tuples of Verdict
        Per joint, the recommended drive's ``peak_margin``, ``rms_margin``, ``thermal_margin`` and
        ``speed_margin`` (rating / need) against ``motor_margin``; every one fails at a joint without
        a feasible candidate (see :func:`~shoulder_ctrl.motors.decision.joint_verdicts`).
    variants : VariantGroups or None
        Voltage variants of one motor with one gearhead, grouped (the tables show a group once).
    motor_margin : float
        The threshold of the verdicts (``criteria.motor_margin`` of the problem).
    """

    success: bool
    message: str
    catalog: Catalog
    candidates: CandidateSet
    options: SizingOptions
    evaluations: tuple
    checks: dict
    rankings: tuple
    notes: tuple = ()
    backend: str = ""
    elapsed_s: float = 0.0
    codesign: Any = None
    verdicts: tuple = ()
    variants: VariantGroups | None = None
    motor_margin: float = 1.0
    #: the closed loop over the top configurations (:class:`shoulder_ctrl.selection_loop.ClosedLoopSelection`),
    #: when it ran: the decision is then its pick, with the margins on the pick's own planned cycle
    closed_loop: Any = None

    # ------------------------------------------------------------------ queries
    def status(self, check: str) -> np.ndarray:
        return self.checks[f"{check}.status"]

    def reason(self, c: int, j: int) -> str:
        """Why candidate ``c`` fails at joint ``j`` (or what is unverified); '' when feasible."""
        names = [e.cycle.name for e in self.evaluations]
        fails, skips = [], []
        for chk, (_, unit) in CHECKS.items():
            st = self.checks[f"{chk}.status"][c, j]
            if st == FAIL:
                v, lim = self.checks[f"{chk}.value"][c, j], self.checks[f"{chk}.limit"][c, j]
                cyc = names[int(self.checks[f"{chk}.cycle"][c, j])]
                u = "" if unit == "-" else f" {unit}"
                shown = "runaway" if not np.isfinite(v) else f"{v:.4g}"
                where = f" on {cyc}" if len(names) > 1 else ""
                fails.append(f"{chk} {shown} > {lim:.4g}{u}{where}")
            elif st == SKIP:
                skips.append(f"{chk} (no {', '.join(missing_keys(self.candidates.params, c, chk)) or 'value'})")
        if fails:
            return "; ".join(fails)
        if skips:
            return "unverified: skipped " + "; ".join(skips)
        return ""

    def binding_check(self, c: int, j: int) -> str:
        """The check with the smallest margin for candidate ``c`` at joint ``j``."""
        best, name = np.inf, ""
        for chk in CHECKS:
            m = self.checks[f"{chk}.margin"][c, j]
            if np.isfinite(m) and m < best:
                best, name = m, chk
            elif m == -np.inf:
                return chk
        return name

    def short_reason(self, c: int, j: int) -> str:
        """The failing (or skipped) checks by name; the binding check of a feasible candidate."""
        st = {chk: int(self.checks[f"{chk}.status"][c, j]) for chk in CHECKS}
        fails = [k for k, v in st.items() if v == FAIL]
        if fails:
            return "fails " + ", ".join(fails)
        skips = [k for k, v in st.items() if v == SKIP]
        if skips:
            return "skipped " + ", ".join(skips)
        return "binding " + self.binding_check(c, j)

    def _grouped(self, joint: int) -> list[tuple[int, int, list[int]]]:
        """Ranked (verdict, head, other variants) of one joint: one entry per variant group and verdict."""
        r = self.rankings[joint]
        group = self.variants.group if self.variants is not None else np.arange(len(self.candidates))
        entries, where = [], {}
        for c in r.order:
            c = int(c)
            key = (int(group[c]), int(r.verdict[c]))
            if key in where:
                entries[where[key]][2].append(c)
            else:
                where[key] = len(entries)
                entries.append((int(r.verdict[c]), c, []))
        return entries

    def also(self, joint: int, others: list[int]) -> str:
        """The other variants of a group, e.g. ``"also: 24 V (651607), 36 V (651608)"`` ('' when none)."""
        if not others or self.variants is None:
            return ""
        return "also: " + ", ".join(self.variants.label[c] for c in others)

    def table(self, joint: int, top: int | None = 10, *, include_rejected: bool = True,
              compact: bool = False) -> tuple[list[str], list[list]]:
        """Ranked rows for one joint: header and rows (feasible, unverified, then rejected).

        Voltage variants of one motor with one gearhead and the same verdict are one row: the best
        variant, the others in the last column (``also: 24 V (651607), ...``); ranks count rows.
        ``top`` limits the feasible and the unverified rows each (None: all); rejected rows
        (every one with its reason) follow when ``include_rejected``. ``compact`` gives fewer
        columns (for a terminal) with the check names instead of the full reasons.
        """
        r = self.rankings[joint]
        cs = self.candidates
        if compact:
            header = ["#", "motor", "gearhead", "N", "kg", "verdict", "rating/need", "checks", "variants"]
        else:
            header = ["rank", "motor", "gearhead", "N", "mass kg", "verdict", "min rating/need", "binding",
                      "peak tau_m N*m", "rms tau_m N*m", "T_w degC", "reason / note", "variants"]
        rows, counts = [], {FEASIBLE: 0, UNVERIFIED: 0, REJECTED: 0}
        for rank_, (v, c, others) in enumerate(self._grouped(joint), start=1):
            counts[v] += 1
            if (v != REJECTED and top is not None and counts[v] > top) or (v == REJECTED and not include_rejected):
                continue
            mass = cs.mass[c]
            # one margin everywhere: rating / need (>= 1 passes) of the binding check
            margin = rating_ratio(r.min_margin[c]) if np.isfinite(r.min_margin[c]) else "-"
            if compact:
                rows.append([rank_, cs.motor_ids[c], cs.gear_ids[c], float(cs.ratio[c]),
                             float(mass) if np.isfinite(mass) else "?", VERDICTS[v], margin,
                             self.short_reason(c, joint), self.also(joint, others)])
                continue
            rows.append([rank_, cs.motor_ids[c], cs.gear_ids[c], float(cs.ratio[c]),
                         float(mass) if np.isfinite(mass) else "unknown", VERDICTS[v], margin,
                         self.binding_check(c, joint),
                         _num(self.checks["peak_torque.value"][c, joint]),
                         _num(self.checks["rms_torque.value"][c, joint]),
                         _num(self.checks["winding_max_C"][c, joint]), self.reason(c, joint),
                         self.also(joint, others)])
        return header, rows

    def for_cycle(self, k: int) -> "SelectionResult":
        """The same study restricted to its k-th duty cycle (checks and ranking of that cycle alone)."""
        e = self.evaluations[k]
        checks = _aggregate([e])
        rankings = rank(checks, self.candidates, self.options.objective)
        ok = all(r.n_feasible for r in rankings)
        msg = f"cycle {e.cycle.name}: " + ("; ".join(f"joint {j + 1}: {self.candidates.label(r.best)}"
                                                     for j, r in enumerate(rankings)) if ok else "no feasible candidate at some joint")
        return dataclasses.replace(self, success=ok, message=msg, evaluations=(e,), checks=checks,
                                   rankings=rankings, codesign=None,
                                   verdicts=joint_verdicts(checks, rankings, self.motor_margin))

    def best(self, joint: int) -> dict | None:
        c = self.rankings[joint].best
        if c is None:
            return None
        cs = self.candidates
        return {"motor": cs.motor_ids[c], "gearhead": cs.gear_ids[c], "ratio": float(cs.ratio[c]),
                "mass_kg": float(cs.mass[c]) if np.isfinite(cs.mass[c]) else None, "index": c}

    def decision(self) -> list[dict]:
        """What to buy, per joint: motor, gearhead, ratio, mass, cost and the four margins.

        Returns
        -------
        list of 3 dict
            See :func:`~shoulder_ctrl.motors.decision.decision_entry` (keys ``motor_id``,
            ``motor_name``, ``gearhead_id``, ``gearhead_name``, ``ratio``, ``mass_kg``, ``cost``,
            ``cost_currency``, ``margins``), plus ``status``: the worst of the joint's verdicts.
        """
        out = []
        loop = self.closed_loop
        pick = loop.pick if loop is not None else None
        for j, r in enumerate(self.rankings):
            c = r.best if loop is None else (None if pick is None else pick.candidates[j])
            entry = decision_entry(self.catalog, self.candidates, self.checks, c, j)
            if pick is not None:         # margins on the cycle the pick was planned with (rating / need)
                own = pick.margins[j] if pick.margins else {}
                entry["margins"] = {k: own.get(k) for k in entry["margins"]}
                entry["binding_check"], entry["binding_margin"] = own.get("binding_check"), own.get("binding_margin")
            entry["status"] = worst(self.verdicts[j]) if self.verdicts else ("pass" if c is not None else "fail")
            out.append(entry)
        return out

    def summary(self) -> dict:
        """JSON-able summary (see the CLI's ``--json``)."""
        joints = []
        for j, r in enumerate(self.rankings):
            c = r.best
            entry = {"joint": j + 1, "best": self.best(j), "n_feasible": r.n_feasible,
                     "n_unverified": r.n_unverified, "n_rejected": r.n_rejected,
                     "peak_torque_margin": None, "rms_torque_margin": None}
            if c is not None:
                entry.update({            # margins as rating / need (>= 1 passes)
                    "peak_torque_margin": rating_ratio(self.checks["peak_torque.margin"][c, j]),
                    "rms_torque_margin": rating_ratio(self.checks["rms_torque.margin"][c, j]),
                    "min_margin": rating_ratio(r.min_margin[c]), "binding_check": self.binding_check(c, j),
                    "winding_temperature_C": self.checks["winding_max_C"][c, j],
                    "margins": {k: rating_ratio(self.checks[f"{k}.margin"][c, j]) for k in CHECKS},
                    "motor_peak_torque_Nm": self.checks["peak_torque.value"][c, j],
                    "motor_rms_torque_Nm": self.checks["rms_torque.value"][c, j],
                    "motor_peak_speed_rad_s": self.checks["motor_speed.value"][c, j]})
            counts: dict[str, int] = {}
            for chk in CHECKS:
                counts[chk] = int(np.sum(self.checks[f"{chk}.status"][:, j] == FAIL))
            entry["rejections_by_check"] = counts
            entry["verdicts"] = [v.to_dict() for v in self.verdicts[j]] if self.verdicts else []
            entry["load"] = {e.cycle.name: {k: (v[j] if isinstance(v, np.ndarray) else v)
                                            for k, v in e.load.summary().items()} for e in self.evaluations}
            joints.append(entry)
        return {"success": self.success, "message": self.message, "catalog": self.catalog.path,
                "objective": self.options.objective,
                "objective_note": objective_note(self.candidates, self.options.objective) or None,
                "decision": self.decision(), "n_candidates": len(self.candidates),
                "n_motors": len(self.catalog.motors), "n_gearheads": len(self.catalog.gearheads),
                "cycles": [{"name": e.cycle.name, "duration_s": e.cycle.duration, "dwell_s": e.cycle.dwell,
                            "n_samples": len(e.cycle.t)} for e in self.evaluations],
                "options": dataclasses.asdict(self.options), "backend": self.backend,
                "elapsed_s": self.elapsed_s, "joints": joints, "notes": list(self.notes),
                "codesign": self.codesign.summary() if self.codesign is not None else None,
                "closed_loop": self.closed_loop.summary() if self.closed_loop is not None else None}


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else ("inf" if x == np.inf else "-")


def _aggregate(evals: list[CycleEvaluation]) -> dict:
    """Worst case over the cycles, check by check (the cycle with the smallest margin)."""
    if len(evals) == 1:
        out = dict(evals[0].checks)
        for chk in CHECKS:
            out[f"{chk}.cycle"] = np.zeros_like(out[f"{chk}.status"], dtype=np.int16)
        return out
    out = {}
    for chk in CHECKS:
        st = np.stack([e.checks[f"{chk}.status"] for e in evals])            # (K, C, 3)
        mg = np.stack([e.checks[f"{chk}.margin"] for e in evals])
        # worst: a failure first, then the smallest margin; a skip wins over a pass
        key = np.where(st == FAIL, -1e300 + np.nan_to_num(mg, nan=0.0, neginf=-1e299),
                       np.where(st == SKIP, -1e200, np.where(st == NA, 1e300, np.nan_to_num(mg, nan=0.0))))
        k = np.argmin(key, axis=0)
        take = lambda name: np.take_along_axis(np.stack([e.checks[name] for e in evals]), k[None], 0)[0]
        for field_ in ("value", "limit", "margin", "status"):
            out[f"{chk}.{field_}"] = take(f"{chk}.{field_}")
        out[f"{chk}.cycle"] = k.astype(np.int16)
    for name in ("winding_max_C", "rating_temperature_C", "winding_mean_C", "loss_mean_W"):
        out[name] = np.max(np.stack([e.checks[name] for e in evals]), axis=0)
    return out


def rank(checks: dict, cand: CandidateSet, objective: str) -> tuple:
    """Rank the candidates of each joint (see :class:`JointRanking`)."""
    if objective not in OBJECTIVES:
        raise InputError(f"objective = {objective!r}: must be one of {', '.join(OBJECTIVES)}")
    rankings = []
    C = len(cand)
    for j in range(3):
        st = np.stack([checks[f"{chk}.status"][:, j] for chk in CHECKS], axis=1)
        mg = np.stack([checks[f"{chk}.margin"][:, j] for chk in CHECKS], axis=1)
        verdict = np.where((st == FAIL).any(1), REJECTED, np.where((st == SKIP).any(1), UNVERIFIED, FEASIBLE))
        with np.errstate(all="ignore"):
            ran = np.isfinite(mg) | (mg == -np.inf)
            min_margin = np.where(ran.any(1), np.min(np.where(ran, mg, np.inf), axis=1), np.nan)
        mm = np.nan_to_num(min_margin, nan=-np.inf)
        if objective == "mass":
            primary, secondary = cand.mass, -mm
        elif objective == "cost":       # known cost: by cost, then mass; unknown cost: by margin
            primary = cand.cost
            secondary = np.where(np.isfinite(primary), np.nan_to_num(cand.mass, nan=np.inf), -mm)
        else:
            primary, secondary = -mm, np.nan_to_num(cand.mass, nan=np.inf)
        unknown = ~np.isfinite(primary)
        primary = np.where(unknown, 0.0, primary)
        # rejected: closest to passing first
        prim = np.where(verdict == REJECTED, -mm, primary)
        unk = np.where(verdict == REJECTED, False, unknown)
        order = np.lexsort((np.arange(C), secondary, prim, unk, verdict))
        rankings.append(JointRanking(j, order, verdict, min_margin))
    return tuple(rankings)


def _study_notes(catalog: Catalog, cand: CandidateSet, checks: dict, options: SizingOptions, loads) -> list[str]:
    notes = [objective_note(cand, options.objective)] if objective_note(cand, options.objective) else []
    p = cand.params
    if not np.isfinite(p["tau_peak"]).any():
        notes.append("no motor in the catalogue has peak_torque_Nm: peak torque is checked against the stall "
                     "torque at the winding temperature (the end of the speed-torque line); how long an overload "
                     "may last is left to the thermal model")
    else:
        n = int((~np.isfinite(p["tau_peak"])).sum())
        if n:
            notes.append(f"{n} candidates have no peak_torque_Nm: their peak torque is checked against the stall torque")
    notes.extend(assumption_notes(catalog))
    if len(catalog.gearheads):
        notes.append("gearhead inertia_kgm2 is taken as seen at the gearhead input (motor side); the datasheet "
                     "efficiency is used at every load and in both directions (back-driving: tau_m = tau_L eta / N); "
                     "no-load gear losses are not modelled")
    n_rec = int((~np.isfinite(p["omega_max"]) & np.isfinite(p["omega_rec"])).sum())
    if n_rec:
        notes.append(f"{n_rec} candidates have no max_speed_rad_s: motor speed is checked against max_recommended_speed_rad_s")
    no_tc = np.isfinite(p["R_th1"]) & np.isfinite(p["R_th2"]) & ~(np.isfinite(p["tau_w"]) & np.isfinite(p["tau_th_m"]))
    if no_tc.any():
        notes.append(f"{int(no_tc.sum())} candidates have no thermal time constants: the winding temperature is the "
                     "steady state of the mean loss (no ripple)")
    no_tmax = ~np.isfinite(p["T_max"])
    if no_tmax.any():
        notes.append(f"{int(no_tmax.sum())} candidates have no max_winding_temperature_C: ratings are taken at the "
                     "computed winding temperature, or at 25 degC without a thermal model, and the temperature check is skipped")
    notes.append(f"thermal model: two-node datasheet network, ambient {options.ambient_temperature_C:g} degC, "
                 f"R(T) = R_25 (1 + {options.copper_coefficient:g} (T - 25)), k_t(T) = k_t25 (1 + "
                 f"{options.magnet_coefficient:g} (T - 25)); copper losses only")
    if math.isfinite(options.max_inertia_ratio):
        notes.append(f"inertia ratio limit {options.max_inertia_ratio:g} (load inertia / N^2 over rotor inertia; "
                     "a servo-tuning rule, set max_inertia_ratio = inf to drop it)")
    for ld in loads:
        notes.extend(ld.cycle.notes)
    return notes


def select(problem, catalog: Catalog | None = None, cycles: Sequence = ("motion",), options: SizingOptions | None = None,
           *, scheduler=None, progress: bool | Callable = False, dt: float = 1e-3, dwell: float = 0.0,
           workers: int | None = None, cand: CandidateSet | None = None) -> SelectionResult:
    """Run the selection study: every candidate, every check, every joint, every cycle.

    Parameters
    ----------
    problem : Problem
    catalog : Catalog, optional
        Default: the shipped catalogue.
    cycles : sequence of str or DutyCycle
        Cycle specifications (see :func:`duty_cycle`) or ready duty cycles.
    options : SizingOptions, optional
    scheduler : str or distributed.Client, optional
        Address of a Dask scheduler; the candidate blocks then run there (same blocks, same
        results as the local run).
    progress : bool or callable
        True: a progress bar on stderr when it is a terminal, else one line per step on stderr
        (``sizing 260 candidates x 2 cycle(s): 6/6 in 0.41 s``); a callable gets
        ``(description, done, total, elapsed_s)`` after every candidate block.
    dt, dwell : float
        Sample spacing and rest time per cycle, s (for cycles given as specifications).
    workers : int, optional
        Local threads (default min(4, CPUs)).
    cand : CandidateSet, optional
        Candidates to evaluate (default: :func:`candidates` of the catalogue).

    Returns
    -------
    SelectionResult
        ``success`` is False when some joint has no feasible candidate (the message names it).
    """
    t0 = time.perf_counter()
    options = options or SizingOptions()
    catalog = catalog or load_catalog()
    cand = cand if cand is not None else candidates(catalog, direct_drive=options.direct_drive)
    if not len(cycles):
        raise InputError("cycles: at least one duty cycle is needed")
    model = load_model(problem)
    runner = _Runner(scheduler, workers)        # first: a bad --scheduler is refused before the cycles' work
    loads = []
    names = ", ".join(spec.name if isinstance(spec, DutyCycle) else str(spec) for spec in cycles)
    step = _Progress(progress, len(cycles), f"duty cycles and joint loads ({names})")
    try:
        for spec in cycles:
            cyc = spec if isinstance(spec, DutyCycle) else duty_cycle(problem, spec, dt=dt, dwell=dwell)
            loads.append(joint_loads(problem, cyc, model))
            step(1)
    except BaseException:
        runner.close()
        raise
    finally:
        step.close()
    n_blocks = len(_chunks(len(cand), options.chunk_size)) * len(loads)
    bar = _Progress(progress, n_blocks, f"sizing {len(cand)} candidates x {len(loads)} cycle(s)")
    try:
        evals = []
        for ld in loads:
            feats = _load_features(ld, options)
            evals.append(CycleEvaluation(ld, runner.run(feats, cand, options, bar)))
        backend = runner.backend
    finally:
        bar.close()
        runner.close()
    checks = _aggregate(evals)
    rankings = rank(checks, cand, options.objective)
    notes = _study_notes(catalog, cand, checks, options, loads)
    picks: dict = {}
    for j, r in enumerate(rankings):
        if r.best is not None:
            picks.setdefault(r.best, []).append(j + 1)
    notes += pick_assumptions(catalog, cand, picks)
    empty = [j + 1 for j, r in enumerate(rankings) if r.n_feasible == 0]
    if empty:
        details = []
        for j in empty:
            r = rankings[j - 1]
            details.append(f"joint {j}: {r.n_unverified} unverified, {r.n_rejected} rejected")
        message = "no candidate passes every check at " + "; ".join(details)
    else:
        # known values rank first: a winner without one means no feasible candidate of its joint has one
        values = {"mass": cand.mass, "cost": cand.cost}.get(options.objective)
        unknown = [values is not None and not np.isfinite(values[r.best]) for r in rankings]
        obj = options.objective
        picks = [f"joint {j + 1}: {cand.label(r.best)}" + (f" (by margin: {obj} unknown for every feasible candidate)"
                                                          if unknown[j] and not all(unknown) else "")
                 for j, r in enumerate(rankings)]
        how = (f"best by margin ({obj} unknown for every feasible candidate)" if all(unknown)
               else f"best by {obj}")
        message = f"{len(cand)} candidates on {len(loads)} cycle(s); {how}: " + "; ".join(picks)
    threshold = criteria_for(problem)["motor_margin"]
    return SelectionResult(not empty, message, catalog, cand, options, tuple(evals), checks, rankings,
                           tuple(notes), backend, time.perf_counter() - t0,
                           verdicts=joint_verdicts(checks, rankings, threshold),
                           variants=variant_groups(catalog, cand), motor_margin=threshold)
