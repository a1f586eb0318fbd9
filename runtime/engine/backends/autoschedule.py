"""`--schedule auto`: each planned graph timed on this CPU at 1 thread and at every core (the warm-up's
timer, warmup.py), and the schedule chosen from that thread scaling for the run's objective
(`schedules.choose_schedule`). Where nothing can be timed (an accelerator, --backend torch, an export
without check frames) the default schedule, with the reason.
"""

from __future__ import annotations

from sparc.runtime.engine.backends.choice import OPENVINO, ORT
from sparc.runtime.engine.backends.warmup import Warmup
from sparc.runtime.engine.execution import CPU, ThreadBudget, cpu_cores, default_budget, default_schedule
from sparc.runtime.engine.manifest import ManifestError
from sparc.runtime.engine.schedules import Scaling, Schedule, ScheduleChoice, choose_schedule, objective_of
from sparc.spec import GRAPH_NAMES


def planned(manifest, backend: str, precision: str, providers: list[str]) -> dict[str, tuple[str, str]]:
    """{graph: (runner, precision)} the backend would run (before OpenVINO's check on this CPU)."""
    budget = ThreadBudget(dict.fromkeys(GRAPH_NAMES, cpu_cores()))
    if backend == OPENVINO:
        from sparc.runtime.engine.backends.openvino import plan

        steps = plan(manifest, precision, budget)
        return {g: (s["runner"], s["precision"]) for g, s in steps.items()}
    from sparc.runtime.engine.backends.ort import ort_plan

    return {g: (ORT, s["precision"]) for g, s in ort_plan(manifest, precision, providers, budget).items()}


def auto_schedule(manifest, execution, providers: list[str], cores: int | None = None) -> ScheduleChoice:
    """What `--schedule auto` runs: `choose_schedule` from each planned graph's times at 1 and all cores
    for execution.objective; the default schedule, with the reason, where nothing can be timed (an
    accelerator, --backend torch, an export without check frames)."""
    cores = cores or cpu_cores()
    objective = objective_of(execution.objective)
    why = _untimeable(manifest, execution.backend, providers)
    if why is None:
        warm = Warmup(manifest)
        steps = planned(manifest, execution.backend, execution.precision, providers)
        scaling = {}
        for g, (runner, prec) in steps.items():
            times = warm.times(g, [(runner, prec, 1), (runner, prec, cores)])
            one, many = times.get((runner, prec, 1)), times.get((runner, prec, cores))
            scaling[g] = Scaling(one, many, cores)
        return choose_schedule(scaling, cores, objective)
    schedule = default_schedule(providers, cores)
    intra = default_budget(schedule.value, cores).intra
    return ScheduleChoice(schedule, intra, objective, {}, f"{schedule.value}: the default ({why})")


def _untimeable(manifest, backend: str, providers: list[str]) -> str | None:
    """Why `auto` cannot time this run's graphs, None when it can."""
    if any(p != CPU for p in providers):
        return f"not timed on {providers[0]}"
    if backend not in (ORT, OPENVINO):
        return f"--backend {backend} is not timed"
    if backend == OPENVINO:
        from sparc.runtime.engine.backends.openvino_graph import import_openvino

        import_openvino()  # BackendError naming the extra when it is missing
    try:
        stored = [manifest.check_data(g) for g in GRAPH_NAMES]
    except ManifestError as e:
        return f"its check frames cannot be read: {e}"
    if any(s is None for s in stored):
        return "the export stores no check frames to time; re-export to have auto measured"
    return None


def auto_budget(choice: ScheduleChoice, threads: str | None, cores: int | None = None) -> ThreadBudget:
    """The thread budget of an `auto` choice: its threads per graph, unless --threads names them."""
    from sparc.runtime.engine.execution import parse_threads

    budget = parse_threads(threads, choice.schedule.value, cores)
    if threads:
        return budget
    return ThreadBudget(dict(choice.intra), spinning=choice.schedule == Schedule.SEQUENTIAL)
