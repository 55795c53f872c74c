"""Test doubles for the registering and inspection stages (issue 7's code), so the controller's
own handling — transfer, per-leaf files, resume, skip, contact, retract — is tested fast.

The double leaf inspection really drives the simulated devices through the ``call`` it is
given (the turntable turns, the arm leaves park and comes back, the camera captures), so the
interlocks, the journal and e-stop act on it as on the real loop.  Its coverage per attempt
is scripted in the recipe (``_coverages``: leaf → list) and its images are the captured frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from drivers.atomic_files import fsync_write
from drivers.interfaces import ContactDetected, JointTrajectory
from station import stages_pipeline

LEAVES = [2, 4, 6]
DEFAULT_COVERAGES = {2: [0.9], 4: [0.3, 0.8], 6: "skip"}


def double_hand_eye(run, out):
    with stages_pipeline.staged_output(run, out, "registering") as tmp:
        if tmp is not None:
            T = np.eye(4)
            T[:3, 3] = [0.5, -0.45, 0.3]
            fsync_write(tmp / "hand_eye.json", json.dumps({"T_base_cam": T.tolist(),
                                                           "source": "test double"}).encode())


def double_register(run, hand_eye_file, out):
    tt, cam = run.devices.inspection_turntable, run.devices.inspection_camera
    with stages_pipeline.staged_output(run, out, "registering") as tmp:
        if tmp is not None:
            angles = {}
            for k, a in enumerate((0.0, 2.0, 4.0)):
                angles[k] = run.bus.call(tt, "rotate_to", a)
                run.bus.call(cam, "capture")
            run.bus.call(tt, "rotate_to", 0.0)
            fsync_write(tmp / "registration.json", json.dumps({"angles": angles}).encode())


def double_leaves(run):
    return [] if run.recipe["leaves"]["select"] == "none" else list(LEAVES)


def double_context(run):
    return {"coverages": {int(k): v for k, v in
                          (run.recipe.get("_coverages") or DEFAULT_COVERAGES).items()},
            "contact": set(run.recipe.get("_contact_leaves", [])), "q_park": run.bus.park_q}


class Skip:
    def __init__(self, reason):
        self.reason = reason


class DoubleLeafInspection:
    def __init__(self, ctx, leaf, attempt=1):
        self.ctx, self.leaf, self.attempt = ctx, int(leaf), int(attempt)

    def to_json(self):
        return {"leaf": self.leaf, "attempt": self.attempt}

    @classmethod
    def from_json(cls, ctx, d):
        return cls(ctx, d["leaf"], d["attempt"])

    def choose(self):
        script = self.ctx["coverages"].get(self.leaf, [0.9])
        return Skip("no collision-free plan reaches it (double)") if script == "skip" else self

    def align(self, call, turntable, *, arm=None, camera=None, out_dir=None):
        call(turntable, "rotate_to", 0.3 * self.leaf + 0.1 * self.attempt)
        f = call(camera, "capture")
        cv2.imwrite(str(Path(out_dir) / f"before-{self.attempt}.png"),
                    cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))

    def _move(self, call, arm, dq):
        q0 = np.asarray(arm.joint_positions(), float)
        q1 = self.ctx["q_park"] + np.asarray(dq, float)
        call(arm, "execute", JointTrajectory([0.0, 0.5], [q0, q1]))

    def position(self, call, arm):
        self._move(call, arm, [0.05, 0, 0, 0, 0, 0, 0])

    def manipulate(self, call, arm):
        self._move(call, arm, [0.08, 0, 0, 0, 0, 0, 0])
        if self.leaf in self.ctx["contact"]:  # like the real loop: back out to park, then raise
            self._move(call, arm, np.zeros(7))
            raise ContactDetected(arm.name, "contact at t=0.4 s: ring–leaf-9 (double)")

    def capture(self, call, camera, out_dir):
        f = call(camera, "capture")
        p = Path(out_dir) / f"after-{self.attempt}.png"
        cv2.imwrite(str(p), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
        c = self.ctx["coverages"][self.leaf][self.attempt - 1]
        return {"measured_coverage": c, "predicted_coverage": c + 0.05, "image": str(p),
                "measure_notes": ["double"]}

    def retract(self, call, arm):
        if self.attempt > len(self.ctx["coverages"][self.leaf]):
            # like the real loop: an adjust that found no π drops the plan the retract needs
            raise RuntimeError("no plan chosen (retract after a failed adjust)")
        self._move(call, arm, np.zeros(7))

    def adjust(self, measured):
        self.attempt += 1
        return self.attempt <= len(self.ctx["coverages"][self.leaf])


def double_leaf_inspection(run, ctx, leaf, plan=None):
    return DoubleLeafInspection.from_json(ctx, plan) if plan is not None else \
        DoubleLeafInspection(ctx, leaf)


DOUBLES = {"hand_eye": double_hand_eye, "register": double_register,
           "leaves_to_inspect": double_leaves, "inspection_context": double_context,
           "leaf_inspection": double_leaf_inspection}
