"""Active view selection (ACTOR): ``polypose active train / eval / run / demo``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    pass
from .common import app, console, err_console, shelf_frames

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


def _agent(policy: Path | None, n_cameras: int) -> tuple[Any, str]:
    """The policy to run and how to name it: ``--policy`` or the shipped agent for a rig of ``n_cameras``."""
    from ..active.shipped import load_shipped, manifest, policy_for_rig
    from ..active.train import load_policy

    if policy is not None:
        if not policy.is_file():
            from ..errors import MissingInputError

            raise MissingInputError("no such policy file", policy, "pass a policy.pt written by polypose active "
                                    "train, or leave --policy out for the shipped agent")
        return load_policy(policy), str(policy)
    name = policy_for_rig(n_cameras)
    info = manifest().get(name, {})
    return load_shipped(name), f"shipped:{name} (seed {info.get('picked_seed')}, sha256 {info.get('sha256', '')[:12]})"


@active_app.command("eval")
def active_eval(
    policy: Annotated[Path | None, typer.Option(help="policy.pt of ACTOR (default: the agent shipped for the rig)")
                      ] = None,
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
    shelf: Annotated[bool, typer.Option("--shelf", help="real people: Shelf's OpenPose detections of its 5 "
                                                        "cameras against its ground truth (k = 2-4 and auto)")
                     ] = False,
    frames: Annotated[str | None, typer.Option(help="with --shelf: Shelf frames first:stop (default 300:450)")
                      ] = None,
    gt: Annotated[Path | None, typer.Option(help="with --shelf: a ground-truth file whose first frame is "
                                                 "--frames' first")
                  ] = None,
) -> None:
    """Table 1, Fig. 2 and Fig. 3 of the ACTOR paper on the test scenes (or on Panoptic ground truth, or Shelf)."""
    from ..active.data import panoptic_episodes
    from ..active.evaluate import evaluate, plot_figures, table1
    from ..active.train import load_policy
    from ..datasets import find_data_dir

    wanted = methods.split(",")
    if shelf:
        from ..active.evaluate import SHELF_METHODS, evaluate_shelf_active, shelf_table

        nets = {}
        agent = None
        if "actor" in wanted:
            nets["actor"], agent = _agent(policy, 5)
        doc = evaluate_shelf_active(data or find_data_dir(required=True) or Path("."), nets,
                                    shelf_frames(frames) if frames is not None else (300, 450), gt, seeds,
                                    [m for m in wanted if m in SHELF_METHODS],
                                    progress=None if as_json else lambda msg: err_console.print(f"  {msg}"))
        doc["agent"] = agent
        if out is not None:
            from ..io.atomic import atomic_write_bytes

            atomic_write_bytes(out / "result.json", json.dumps(doc, indent=1).encode())
        if as_json:
            print(json.dumps(doc))
        else:
            console.print(f"Shelf frames {doc['frames'][0]}-{doc['frames'][1] - 1}, {doc['people']} people, "
                          f"{seeds} seeds (seed s starts at camera s mod 5); agent: {agent}")
            console.print(shelf_table(doc))
        return
    if frames is not None or gt is not None:
        raise typer.BadParameter("--frames and --gt go with --shelf", param_hint="--frames")
    nets = {k: load_policy(p) for k, p in (("actor_ob", policy_ob),) if p is not None}
    agent = None
    if any(m.startswith("actor") and m != "actor_ob" for m in wanted):
        from ..sim import named_rig

        nets["actor"], agent = _agent(policy, len(named_rig(rig, data).rig))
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
           "scenes": scenes, "seeds": seeds, "data": main_kind, "agent": agent, "all": result}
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
    session: Annotated[Path, typer.Argument(help="a session: videos/ or images/ with a calibration; OpenPose JSON "
                                                 "folders per camera in openpose/; Shelf-style detections/*.txt; or "
                                                 "one written by polypose sim")],
    policy: Annotated[Path | None, typer.Option(help="policy.pt of a trained agent (default: the shipped one for "
                                                     "the rig)")] = None,
    budget: Annotated[int, typer.Option(help="cameras per time step at most (B)")] = 10,
    cameras: Annotated[int | None, typer.Option(min=2, help="exactly this many cameras per time step (default: "
                                                            "auto, stop once everyone's joints are in two views: "
                                                            "fewest detector calls; more views, better joints)")
                       ] = None,
    calibration: Annotated[Path | None, typer.Option(help="calibration file (default: the session's)")] = None,
    frames: Annotated[str | None, typer.Option(help="time steps start:stop:step of the videos (default every "
                                                    "frame)")] = None,
    out: Annotated[Path | None, typer.Option(help="output folder (default <session>/active)")] = None,
    seed: Annotated[int, typer.Option(help="the initial camera (index, modulo the cameras)")] = 0,
    fps: Annotated[float, typer.Option(min=0.1, help="frame rate of detection files (videos: their own); the "
                                                     "smoothing's gaps and cut-off are in seconds")] = 25.0,
    report: Annotated[bool, typer.Option(help="also write report.html")] = True,
) -> None:
    """Reconstruct a session looking at a few cameras per time step, chosen by the agent; only those are detected."""
    from ..active.run import run_on_detections, run_on_session, run_on_sim_session
    from ..errors import MissingInputError
    from ..io.atomic import atomic_write_bytes
    from ..io.reconstruction import write_reconstruction
    from ..io.video import FrameRange

    if not session.is_dir():
        raise MissingInputError("no such session folder", session, "check the path")
    try:
        FrameRange.parse(frames)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--frames") from None
    folder = out or session / "active"
    src: Any = None
    if (session / "scene.json").is_file() and (session / "ground_truth").is_dir():
        from ..sim.session import read_sim_session

        net, agent = _agent(policy, len(read_sim_session(session)[1]))
        run = run_on_sim_session(session, net, budget, seed)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        dets, rig, src = _recorded_inputs(session, calibration, frames)
        if cameras is not None and cameras > len(rig):
            raise typer.BadParameter(f"the session has {len(rig)} cameras", param_hint="--cameras")
        net, agent = _agent(policy, len(rig))
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeRemainingColumn(), console=err_console) as bar:
            task = bar.add_task("time steps", total=None)

            def tick(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            if dets is None:
                from ..io.video import FrameRange

                err_console.print(f"detecting only the views the agent looks at ({len(rig)} cameras; agent {agent})")
                run = run_on_session(src, rig, net, budget, FrameRange.parse(frames), seed, progress=tick,
                                     cameras=cameras)
            else:
                run = run_on_detections(dets, rig, net, budget, fps, seed, {"session": str(session)}, tick,
                                        cameras)
    run.reconstruction.provenance["agent"] = agent
    path = write_reconstruction(run.reconstruction, folder / "reconstruction.json")
    atomic_write_bytes(folder / "views.json", json.dumps(run.views_doc(), indent=1).encode())
    console.print(run.summary())
    if run.error_mm is not None:
        console.print(f"error {run.error_mm:.0f} mm ({run.hip_aligned_mm:.0f} hip-aligned) against the ground truth")
    console.print(f"→ {path}, {folder / 'views.json'}")
    if report:
        from ..viz.report import write_report

        page = write_report(run.reconstruction, folder / "report.html", src, title="polypose active run",
                            sections=[run.report_section()])
        console.print(f"report: {page}")


def _recorded_inputs(session: Path, calibration: Path | None, frames: str | None) -> tuple[Any, Any, Any]:
    """(detections or None, rig, video session or None) of a session folder."""
    from ..errors import MissingInputError
    from ..io.calibration import read_calibration
    from ..io.video import find_calibration

    cal = calibration or find_calibration(session)
    if cal is None:
        raise MissingInputError("no calibration in the session", session,
                                "put calibration.toml in it or pass --calibration (polypose calibrate makes one)")
    rig = read_calibration(cal)
    if (session / "openpose").is_dir():
        from ..io.detections import read_openpose_cameras

        folders = sorted(p for p in (session / "openpose").iterdir() if p.is_dir())
        dets = read_openpose_cameras(folders, [p.name for p in folders])
        return _frames_of(dets, frames), rig, None
    texts = sorted((session / "detections").glob("*.txt")) if (session / "detections").is_dir() else []
    if texts:
        from ..io.detections import read_shelf_candidates
        from ..match.paf import candidates_to_detections

        if len(texts) != len(rig):
            raise MissingInputError(f"{len(texts)} detection files for {len(rig)} cameras", session / "detections",
                                    "one <camera index>.txt per camera of the calibration")
        # the files do not say where they start: their first frame is frame 0 (Shelf's are its frames 300-600)
        cands = [read_shelf_candidates(p, rig[i].image_size) for i, p in enumerate(texts)]
        return _frames_of(candidates_to_detections(cands, rig.names), frames), rig, None
    from ..io.video import open_session

    return None, rig, open_session([session])


def _frames_of(dets: Any, frames: str | None) -> Any:
    if frames is None:
        return dets
    from ..io.video import FrameRange

    fr = FrameRange.parse(frames)
    keep = (dets.frames >= fr.start) & ((dets.frames < fr.stop) if fr.stop is not None else True)
    keep &= (dets.frames - fr.start) % fr.step == 0
    if not keep.any() or (fr.stop is not None and fr.stop > int(dets.frames[-1]) + 1):
        from ..errors import MissingInputError

        raise MissingInputError(f"--frames {frames} is not inside the detections' frames {int(dets.frames[0])}-"
                                f"{int(dets.frames[-1])} (detection text files are numbered from 0)", None,
                                f"choose --frames inside {int(dets.frames[0])}:{int(dets.frames[-1]) + 1}")
    return dets.select_frames(keep)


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
