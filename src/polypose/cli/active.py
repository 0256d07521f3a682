"""Active view selection (ACTOR): ``polypose active train / eval / run / demo``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

if TYPE_CHECKING:
    pass
from .common import app, console, err_console

active_app = typer.Typer(no_args_is_help=True, help="Active view selection (ACTOR): train, evaluate, demo.")


app.add_typer(active_app, name="active")


def _scene_source(data: Path | None, rig: str = "panoptic") -> Any:
    from ..active.data import SceneSource
    from ..datasets import find_data_dir

    return SceneSource.load(data or find_data_dir(required=True) or Path("."), rig)


def _train_agent(source: Any, out: Path, options: Any, label: str, init: Path | None = None,
                 collector: Any = None) -> Any:
    import torch
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from ..active.train import plot_curve, train

    torch.set_num_threads(1)  # the policy is small: one thread is faster than two fighting over 2 cores
    val = [source.evaluation("val", kind, i)[0] for kind in ("multi", "single") for i in range(4)]
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TextColumn("{task.fields[stats]}"), TimeRemainingColumn(), console=err_console) as bar:
        task = bar.add_task(label, total=options.updates, stats="")

        def report(state: Any) -> None:
            recent = state.curve[-20:]
            ret = sum(r["return"] for r in recent) / len(recent)
            done = sum(r["completed"] for r in recent) / len(recent)
            bar.update(task, completed=state.update,
                       stats=f"return {ret:+.2f}, completed {done * 100:.0f}%, {state.curve[-1]['cameras']:.1f} cams")

        net, state = train(source.training, val, out, options, report, init, collector)
    plot_curve(state.curve, out / "curve.png")
    console.print(f"{label}: {state.update} updates in {state.elapsed_s / 60:.1f} min, best validation return "
                  f"{state.best_val_return:.2f} → {out / 'policy.pt'}, curve {out / 'curve.png'}")
    return net


@active_app.command("train")
def active_train(
    out: Annotated[Path, typer.Option(help="folder for checkpoint.pt, policy.pt, curve.json/png (resumes)")],
    updates: Annotated[int, typer.Option(help="policy updates of 5 active-sequences each")] = 600,
    learning_rate: Annotated[float, typer.Option(help="Adam learning rate")] = 1e-4,
    ablation: Annotated[str, typer.Option(help="'' or 'ob' (ACTOR-ob: the policy sees only the heatmaps)")] = "",
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    rig: Annotated[str, typer.Option(help="panoptic (31 HD cameras) or drone<N> (N viewpoints on a loop)")
                   ] = "panoptic",
    init: Annotated[Path | None, typer.Option(help="policy.pt to fine-tune (e.g. a dome policy on drone scenes)")
                    ] = None,
    data: Annotated[Path | None, typer.Option(help="data folder (default ../shared/data)")] = None,
    workers: Annotated[int | None, typer.Option(help="episode-collecting workers (Ray actors; per-episode random "
                                                     "streams: the result does not depend on N)")] = None,
    ray_address: Annotated[str | None, typer.Option(help="a running Ray cluster for the workers")] = None,
    no_ray: Annotated[bool, typer.Option("--no-ray", help="with --workers: the same collection in this process")]
    = False,
) -> None:
    """Train ACTOR on simulated multi-person scenes in the Panoptic dome (annotation-free REINFORCE)."""
    import functools

    from ..active.data import training_source
    from ..active.distributed import LocalCollector, RayCollector
    from ..active.train import TrainOptions
    from ..datasets import find_data_dir

    if ablation not in ("", "ob"):
        raise ValueError(f"--ablation must be '' or 'ob', got {ablation!r}")
    opts = TrainOptions(updates=updates, learning_rate=learning_rate, only_blob=ablation == "ob", seed=seed)
    collector = None
    if workers is not None or ray_address is not None:
        factory = functools.partial(training_source, str(data or find_data_dir(required=True) or Path(".")), rig)
        collector = (LocalCollector(factory) if no_ray
                     else RayCollector(factory, workers or 1, ray_address, only_blob=opts.only_blob))
    try:
        _train_agent(_scene_source(data, rig), out, opts, "ACTOR-ob" if ablation else "ACTOR", init, collector)
    finally:
        if collector is not None:
            collector.close()


@active_app.command("eval")
def active_eval(
    policy: Annotated[Path | None, typer.Option(help="policy.pt of ACTOR (omit: baselines only)")] = None,
    policy_ob: Annotated[Path | None, typer.Option(help="policy.pt of ACTOR-ob")] = None,
    scenes: Annotated[int, typer.Option(help="test scenes per kind")] = 4,
    seeds: Annotated[int, typer.Option(help="seeds (detector noise and initial cameras)")] = 5,
    methods: Annotated[str, typer.Option(help="comma-separated subset of actor,actor_ob,actor_ntf,random,max_azim,"
                                              "oracle")] = "actor,actor_ob,actor_ntf,random,max_azim,oracle",
    kinds: Annotated[str, typer.Option(help="multi,single")] = "multi,single",
    panoptic_gt: Annotated[Path | None, typer.Option(help="hdPose3d_stage1_coco19 folder: scenes of real people")
                           ] = None,
    calibration: Annotated[Path | None, typer.Option(help="the Panoptic calibration of --panoptic-gt")] = None,
    out: Annotated[Path | None, typer.Option(help="folder for result.json and the figures")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
    rig: Annotated[str, typer.Option(help="panoptic or drone<N>")] = "panoptic",
    data: Annotated[Path | None, typer.Option(help="data folder (default ../shared/data)")] = None,
) -> None:
    """Table 1, Fig. 2 and Fig. 3 of the ACTOR paper on the test scenes (or on Panoptic ground truth)."""
    from ..active.data import panoptic_episodes
    from ..active.evaluate import evaluate, plot_figures, table1
    from ..active.train import load_policy

    nets = {k: load_policy(p) for k, p in (("actor", policy), ("actor_ob", policy_ob)) if p is not None}
    source = _scene_source(data, rig)
    getter = None
    kind_list = [k for k in kinds.split(",") if k]
    if panoptic_gt is not None:
        if calibration is None:
            raise ValueError("--panoptic-gt needs --calibration (the sequence's calibration_<seq>.json)")
        n, getter = panoptic_episodes(panoptic_gt, calibration)
        scenes, kind_list = min(scenes, n), ["panoptic"]
    result = evaluate(source, nets, kind_list, scenes, seeds, methods.split(","),
                      progress=None if as_json else lambda msg: err_console.print(f"  {msg}"), episodes=getter)
    main_kind = kind_list[0]
    keep = ("error_mm", "hip_aligned_mm")
    doc = {"methods": {m: {"auto": {k: r["auto"][k] for k in (*keep, "cameras")},
                           "fixed": {c: {k: v[k] for k in keep} for c, v in r["fixed"].items()}}
                       for m, r in result[main_kind].items()},
           "scenes": scenes, "seeds": seeds, "data": main_kind, "all": result}
    if out is not None:
        from ..io.atomic import atomic_write_bytes

        atomic_write_bytes(out / "result.json", json.dumps(doc, indent=1).encode())
        plot_figures(result, out)
    if as_json:
        print(json.dumps(doc))
        return
    console.print(table1(result))
    if out is not None:
        console.print(f"→ {out / 'result.json'}, {out / 'fig2_error_vs_cameras.png'}, "
                      f"{out / 'fig3_error_vs_budget.png'}")


@active_app.command("run")
def active_run(
    session: Annotated[Path, typer.Argument(help="a session written by polypose sim (e.g. --rig panoptic)")],
    policy: Annotated[Path, typer.Option(help="policy.pt of a trained agent")],
    budget: Annotated[int, typer.Option(help="cameras per time-freeze at most (B)")] = 10,
    out: Annotated[Path | None, typer.Option(help="output folder (default <session>/active)")] = None,
    seed: Annotated[int, typer.Option(help="seed of the initial camera and the simulated appearance")] = 0,
) -> None:
    """Reconstruct a session with a trained agent: the views it chose per time step and the fused 3D people."""
    from ..active.run import run_on_sim_session
    from ..io.atomic import atomic_write_bytes
    from ..io.reconstruction import write_reconstruction

    run = run_on_sim_session(session, policy, budget, seed)
    folder = out or session / "active"
    path = write_reconstruction(run.reconstruction, folder / "reconstruction.json")
    views = {"cameras": run.cameras, "completed": run.completed}
    atomic_write_bytes(folder / "views.json", json.dumps(views, indent=1).encode())
    console.print(f"{len(run.cameras)} time-freezes, {run.mean_cameras:.1f} cameras per time-freeze, "
                  f"{np.mean(run.completed) * 100:.0f}% completed; error {run.error_mm:.0f} mm "
                  f"({run.hip_aligned_mm:.0f} hip-aligned) → {path}, {folder / 'views.json'}")


@active_app.command("demo")
def active_demo(
    out: Annotated[Path, typer.Option(help="output folder")] = Path("out/active-demo"),
    updates: Annotated[int, typer.Option(help="policy updates (about 1.7 s each on 2 cores)")] = 120,
    data: Annotated[Path | None, typer.Option(help="data folder (default ../shared/data)")] = None,
) -> None:
    """Train a small agent for a few minutes on the simulated dome and compare it with the baselines."""
    from ..active.evaluate import evaluate, plot_figures, table1
    from ..active.train import TrainOptions

    source = _scene_source(data)
    net = _train_agent(source, out, TrainOptions(updates=updates, validate_every=40), "ACTOR (demo)")
    result = evaluate(source, {"actor": net}, ("multi",), scenes=3, seeds=2,
                      methods=("actor", "random", "max_azim"), budgets=(10,))
    plot_figures(result, out)
    console.print(table1(result))
