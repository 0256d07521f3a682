"""Run the official MediaPipe Pose (legacy ``mp.solutions.pose``, model_complexity=1 = the "full" model) on videos.

Runs inside ``.venv-mediapipe`` (see bench/requirements-mediapipe.txt), called by bench/bench_detect.py; writes
one ``.npz`` per video with ``keypoints`` (T, 33, 2) in the library's own continuous pixel coordinates (x * w,
y * h; NaN where no pose) and ``seconds`` (T,) per frame (process() only, decode excluded).

    python bench/peer_mediapipe.py --static OUT_DIR VIDEO...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import mediapipe as mp
import numpy as np


def run(video: Path, static: bool, max_frames: int) -> tuple[np.ndarray, np.ndarray]:
    pose = mp.solutions.pose.Pose(static_image_mode=static, model_complexity=1, smooth_landmarks=False,
                                  enable_segmentation=False)
    cap = cv2.VideoCapture(str(video))
    kps, secs = [], []
    while len(kps) < max_frames:
        ok, bgr = cap.read()
        if not ok:
            break
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        t0 = time.perf_counter()
        res = pose.process(rgb)
        secs.append(time.perf_counter() - t0)
        h, w = rgb.shape[:2]
        lm = res.pose_landmarks.landmark if res.pose_landmarks else None
        kps.append([[p.x * w, p.y * h] for p in lm] if lm else np.full((33, 2), np.nan))
    pose.close()
    return np.asarray(kps, float), np.asarray(secs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("videos", type=Path, nargs="+")
    ap.add_argument("--static", action="store_true", help="static_image_mode: the detector on every frame")
    ap.add_argument("--max-frames", type=int, default=10**9)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for v in args.videos:
        kp, secs = run(v, args.static, args.max_frames)
        np.savez(args.out / f"{v.stem}.npz", keypoints=kp, seconds=secs)


if __name__ == "__main__":
    main()
