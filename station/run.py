"""One station run: the machine, the journal, the devices and the steps, wired together.

:class:`Run` is the machine's model.  Its loop runs the current state's step (a worker thread,
so a state timeout or an e-stop is acted on while a step is still busy), then fires the
trigger the step returned.  Operator events (:meth:`pause`, :meth:`resume_run`,
:meth:`abort_run`, :meth:`press_e_stop`, :meth:`skip`) may come from any thread; e-stop stops
every moving device at once, the others take effect at the next step boundary.

A run directory is resumable at any moment: :func:`open_run` of an existing directory reads
its journal and recipe and continues from the first stage not finished.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np

from drivers.atomic_files import fsync_write
from drivers.interfaces import DeviceError
from station.journal import Journal, replay
from station.machine import STAGE_ORDER, STAGES, TERMINAL, build_machine
from station.recipe import check_against_station, dump_recipe, load_recipe
from station.run_devices import DeviceBus
from station.stages import STEPS
from station.stages_pipeline import STATION_HAND_EYE, StageNotBuilt
from station.station_file import eye_names, hand_eye_file, load_station_file, open_station

RECIPE_FILE = "recipe.yaml"
# states that only compute (no device moves): an abort need not wait for their step to end
COMPUTE_STATES = ("calibrating.solving", "reconstructing", "modeling", "annotating")


class RunError(ValueError):
    """A run directory that cannot be started or resumed as asked."""


def stage_of(state: str) -> str:
    return state.split(".", 1)[0]


def state_timeouts(recipe: dict) -> dict[str, float]:
    """Recipe timeouts by machine state: per stage, and per step of the leaf loop."""
    out = {k: float(v) for k, v in recipe["timeouts_s"].items() if k != "inspecting_leaf"}
    leaf = recipe["timeouts_s"].get("inspecting_leaf")
    if leaf:
        out.update({f"inspecting.{s}": float(leaf) for s in STAGES["inspecting"]})
    return out


class Run:
    """The machine's model: state, guards, and the loop that does the work."""

    def __init__(self, run_dir: Path, recipe: dict, station_file: Path | None, *,
                 progress=None, on_state=None, devices=None):
        self.run_dir = Path(run_dir).absolute()  # paths below it join safely from any cwd
        self.recipe = recipe
        self.station_file = station_file
        self.history = replay(self.run_dir) if (self.run_dir / "journal.jsonl").exists() \
            else None
        self.journal = Journal(self.run_dir)
        if self.history is None:
            self.history = replay(self.run_dir)
        self._progress_cb = progress
        self._on_state = on_state  # test hook: called (run, state) on every state entered
        self._devices_given = devices
        # inspection needs both: the recipe asks for it and selects at least some leaves
        self.inspect_enabled = bool(recipe["inspect"]) and recipe["leaves"]["select"] != "none"
        self.return_stage: str | None = None
        self.current_stop = None
        self.leaf = None
        self.leaf_status = None
        self.leaf_reason = None
        self.leaf_attempt = 0
        self.inspection = None  # the current leaf's LeafInspection
        self.inspection_ctx = None  # built once per session, after registering
        self.plant_site = None  # where this session had the operator put the pot
        self.summary: dict = {}
        self.attempts: dict[str, int] = {}
        self.fault_info: dict | None = None
        self._requests: set[str] = set()
        self._resume_evt = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self.t0 = time.monotonic()
        self.stage_t0 = self.t0
        self.bus: DeviceBus | None = None
        self.devices = None
        self.machine = build_machine(self, timeouts=state_timeouts(recipe),
                                     on_timeout=self._on_timeout,
                                     after_state_change=self._entered)
        self._stuck: threading.Thread | None = None

    # ---- guards and bookkeeping the steps use -------------------------------------------
    @property
    def eyes(self) -> list[str]:
        e = self.recipe["scan"]["eyes"]
        return [x for c in self.devices.stereo_cameras for x in c.eyes] if e == "all" else list(e)

    def progress(self, stage: str, **info) -> None:
        if self._progress_cb:
            self._progress_cb(self, stage, info)

    def stage_done(self, stage: str, **info) -> None:
        self.journal.append("stage_done", stage=stage,
                            s=round(time.monotonic() - self.stage_t0, 3), **info)
        if stage not in self.history.stages_done:
            self.history.stages_done.append(stage)
        self.attempts.pop(stage, None)

    def leaf_finished(self, leaf, status: str, **info) -> None:
        rec = self.journal.append("leaf_done", leaf=str(leaf), status=status, **info)
        self.history.leaves_done[str(leaf)] = rec

    def artifact(self, path: Path, stage: str, **info) -> None:
        rec = self.journal.artifact(path, stage, **info)
        self.history.artifacts[rec["path"]] = rec["sha256"]

    def record_views(self, stage: str, d: Path) -> None:
        """Journal views that reached the index but not the journal (a kill between the two)."""
        from station.scan import read_index

        for v in read_index(d):
            rel = str((d / v.file).relative_to(self.run_dir))
            if rel not in self.history.artifacts and (d / v.file).exists():
                rec = self.journal.artifact(d / v.file, stage, stop=v.stop, eye=v.eye,
                                            recovered=True)
                self.history.artifacts[rel] = rec["sha256"]

    # ---- machine callbacks --------------------------------------------------------------
    def _entered(self, *args) -> None:
        src = getattr(self, "_src_state", None)
        dest = self.state
        self.journal.append("transition", source=src, dest=dest)
        if self.bus is not None:
            self.bus.state = dest
        limit = state_timeouts(self.recipe).get(dest) or state_timeouts(self.recipe).get(
            stage_of(dest))
        if stage_of(dest) != stage_of(src or ""):
            self.stage_t0 = time.monotonic()
        if self.bus is not None and (stage_of(dest) != stage_of(src or "")
                                     or dest.startswith("inspecting.")):
            self.bus.deadline = (time.monotonic() + limit) if limit else None
        self._src_state = dest
        self._wake.set()
        if self._on_state:
            self._on_state(self, dest)

    def _on_timeout(self, *args) -> None:
        st = self.state
        t = state_timeouts(self.recipe)
        limit = t.get(st) or t.get(stage_of(st))
        self.journal.append("timeout", state=st, limit_s=limit)
        self._fault(st, "timeout", f"{stage_of(st)} took longer than its {limit} s timeout")

    def _fault(self, state: str, kind: str, message: str, *, retryable: bool = False) -> None:
        self.fault_info = {"state": state, "error": kind, "message": message,
                           "retryable": retryable}
        self.journal.append("fault", **self.fault_info)
        self.return_stage = stage_of(state)
        self.fail()

    # ---- operator events (any thread) ---------------------------------------------------
    def press_e_stop(self, reason: str = "operator") -> None:
        """Stop all motion now, then enter e_stopped; the run ends (resume to continue)."""
        if self.bus is not None:
            self.bus.e_stop(reason)
        if stage_of(self.state) in STAGE_ORDER:
            self.return_stage = stage_of(self.state)
        self.e_stop()
        self._wake.set()
        self._resume_evt.set()

    def request(self, what: str) -> None:
        """``pause``, ``resume``, ``abort``, ``skip_leaf`` or ``retry``, at a step boundary."""
        with self._lock:
            self._requests.add(what)
        self._wake.set()
        if what in ("resume", "abort", "retry"):
            self._resume_evt.set()

    def _take(self, what: str) -> bool:
        with self._lock:
            if what in self._requests:
                self._requests.discard(what)
                return True
        return False

    # ---- the loop -----------------------------------------------------------------------
    def resume_point(self) -> str | None:
        for stage in STAGE_ORDER:
            if stage in ("registering", "inspecting") and not self.inspect_enabled:
                continue
            if stage not in self.history.stages_done:
                return stage
        return None

    def execute(self) -> str:
        """Run until done, fault (retries spent), paused-and-aborted, or e-stop."""
        self.journal.append("run", run_id=self.run_dir.name, recipe=self.recipe["name"],
                            recipe_file=RECIPE_FILE, station=str(self.station_file or "sim"),
                            pid=os.getpid(), session=self.history.sessions + 1,
                            stages_done=list(self.history.stages_done))
        self.return_stage = self.resume_point()
        if self.return_stage is None:
            self.journal.append("outcome", outcome="done", note="nothing left to do")
            return "done"
        devices = self._devices_given or open_station(
            self.station_file, plant=self.recipe["plant"], seed=self.recipe["seed"],
            with_arm=self.inspect_enabled)
        with devices:
            self.journal.append("connected", devices={d.name: d.state().value
                                                      for d in devices.all()})
            self.attach(devices)
            self._src_state = "idle"
            self.start()
            outcome = self._loop()
        self.journal.append("closed", devices=[d.name for d in devices.all()])
        self.journal.append("outcome", outcome=outcome,
                            s=round(time.monotonic() - self.t0, 3), summary=self.summary,
                            fault=self.fault_info if outcome == "fault" else None)
        return outcome

    def attach(self, devices) -> None:
        """Drive ``devices`` (connected): interlocks installed, commands journaled."""
        self.devices = devices
        self.bus = DeviceBus(devices, self.journal, park_q=_park(self.station_file))

    def _loop(self) -> str:
        while True:
            st = self.state
            if st in TERMINAL:
                return st
            if st == "fault":
                if self._take("abort"):
                    self.abort()
                    continue
                if self._auto_retry() or self._take("retry"):
                    self.retry()
                    continue
                return "fault"
            if st == "paused":
                if self._take("abort"):
                    self.abort()
                    continue
                if self._take("resume"):
                    self.resume()
                    continue
                self._resume_evt.wait(0.2)
                self._resume_evt.clear()
                continue
            if self._take("abort"):
                self.abort()
                continue
            if self._take("pause"):
                self.return_stage = stage_of(st)
                self.pause()
                continue
            if self._take("skip_leaf") and stage_of(st) == "inspecting":
                self.leaf_status = "skipped"
                self.skip_leaf()
                continue
            self._run_step(st)

    def _run_step(self, st: str) -> None:
        result: dict = {}

        def work():
            try:
                result["trigger"] = STEPS[st](self)
            except BaseException as e:  # noqa: BLE001 — handed to the loop below
                result["error"] = e

        worker = threading.Thread(target=work, name=f"step {st}", daemon=True)
        self._wake.clear()
        worker.start()
        while worker.is_alive():
            worker.join(0.05)
            if st in COMPUTE_STATES and "abort" in self._requests:
                self._stuck = worker  # no device moves here: abandon the computation now
                return
            if self.state != st:  # a timeout or e-stop moved the machine meanwhile
                worker.join(0.5)  # let a short step finish writing what it has
                if worker.is_alive():
                    self._stuck = worker
                return
        if self.state != st:
            return
        if self.bus is not None and self.bus.estopped.is_set():
            # an e-stop pressed in another thread (its commands are refused now): its own
            # transition decides the state, not the refusal this step met
            t_end = time.monotonic() + 5.0
            while self.state == st and time.monotonic() < t_end:
                time.sleep(0.01)
            return
        if "error" in result:
            e = result["error"]
            if isinstance(e, DeviceError):
                self._fault(st, type(e).__name__, str(e), retryable=True)
            elif isinstance(e, StageNotBuilt):
                self._fault(st, "not_built", str(e))
            elif isinstance(e, (ValueError, FileNotFoundError, RuntimeError, OSError)):
                self._fault(st, type(e).__name__, str(e))
            else:
                raise e
            return
        getattr(self, result["trigger"])()

    def _auto_retry(self) -> bool:
        info = self.fault_info or {}
        r = self.recipe["retries"]
        if not info.get("retryable") or r["on_fault"] != "retry":
            return False
        if getattr(self, "_stuck", None) is not None and self._stuck.is_alive():
            return False  # a step still running in the background: never run two
        stage = stage_of(info["state"])
        n = self.attempts.get(stage, 0) + 1
        if n >= r["max_attempts"]:
            self.journal.append("note", text=f"{stage}: {n} attempts failed; staying in fault")
            return False
        self.attempts[stage] = n
        wait = r["backoff_s"] * r["backoff_factor"] ** (n - 1)
        self.journal.append("retry", stage=stage, attempt=n + 1, after_s=wait)
        self._resume_evt.wait(wait)  # an abort or e-stop ends the wait early
        self._resume_evt.clear()
        if self._take("abort") or self.state != "fault":
            if self.state == "fault":
                self.abort()
            return False
        self.return_stage = stage
        return True


def _park(station_file) -> np.ndarray | None:
    from drivers.yumi_joint_order import controller_deg_to_urdf_rad

    arm = load_station_file(station_file).data["inspection"]["arm"]
    deg = arm.get("park_deg")
    return None if deg is None else controller_deg_to_urdf_rad(np.asarray(deg, dtype=float))


# ---- run directories -------------------------------------------------------------------------


def new_run_id(recipe: dict) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{recipe['name']}-{recipe['plant']}"


def create_run(recipe_arg, station_file: Path | None, out: Path | None) -> Path:
    """Validate everything, then make the run directory; nothing starts on a bad input."""
    recipe = load_recipe(recipe_arg)
    station = load_station_file(station_file)
    check_against_station(recipe, eye_names(station.data))
    run_dir = Path(out) if out is not None else Path("runs") / new_run_id(recipe)
    if (run_dir / "journal.jsonl").exists():
        raise RunError(f"{run_dir} already holds a run; continue it with "
                       f"`botanybot resume {run_dir}` or give another --out")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunError(f"{run_dir} exists and is not empty; give a new --out directory")
    given_hand_eye = _station_hand_eye(station)
    run_dir.mkdir(parents=True, exist_ok=True)
    fsync_write(run_dir / RECIPE_FILE, dump_recipe(recipe).encode())
    if station_file is not None:
        fsync_write(run_dir / "station.yaml", Path(station_file).read_bytes())
    if given_hand_eye is not None:  # kept with the run: resolved once, as the station file said
        fsync_write(run_dir / STATION_HAND_EYE, given_hand_eye)
    return run_dir


def _station_hand_eye(station) -> bytes | None:
    """The hand-eye file the station file names, checked now (nothing starts on a bad one)."""
    path = hand_eye_file(None, station)
    if path is None:
        return None
    from plans.hand_eye import HandEyeError, read_T_base_cam

    line = station.line_of(("inspection", "camera", "hand_eye"))
    try:
        read_T_base_cam(path)
    except (FileNotFoundError, HandEyeError) as e:
        raise RunError(f"{station.path}:{line}: inspection.camera.hand_eye: {e} (calibrate "
                       f"with `botanybot calibrate hand-eye --station {station.path} --out "
                       f"{path}`, or remove the field to calibrate in every run)") from None
    return path.read_bytes()


def open_run(run_dir: Path, **kw) -> Run:
    """The run in ``run_dir``, with the recipe and station file it was started with."""
    run_dir = Path(run_dir)
    if not (run_dir / RECIPE_FILE).exists():
        raise RunError(f"{run_dir}: no {RECIPE_FILE}; not a run directory")
    recipe = load_recipe(run_dir / RECIPE_FILE)
    station = run_dir / "station.yaml"
    h = replay(run_dir) if (run_dir / "journal.jsonl").exists() else None
    if h is not None and h.outcome == "aborted" and not kw.pop("force", False):
        raise RunError(f"{run_dir}: the operator aborted this run; start a new one")
    kw.pop("force", None)
    return Run(run_dir, recipe, station if station.exists() else None, **kw)
