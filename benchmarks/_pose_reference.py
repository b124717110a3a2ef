"""Reference 2D detector for bench_real.py: MediaPipe Pose on crops, run as its own process.

``python _pose_reference.py VIDEO BOXES.json OUT.npz``: for every frame listed in BOXES
(``{"frame": [x0, y0, x1, y1], ...}``, pixels of VIDEO) MediaPipe Pose (legacy ``solutions``
API, model_complexity 1, static images: every frame on its own) runs on that crop, and the 33
landmarks are written back in VIDEO pixels.

It runs under the interpreter given to bench_real.py as ``--reference-python``: MediaPipe's
wheels that ship the pose models (0.10.x) need numpy < 2, so it usually lives in an
environment of its own (``pip install ".[bench-real]"`` there; docs/bench/real.md). It
imports nothing from recogpose.

OUT.npz: ``frames`` (F,) int, ``landmarks`` (F, 33, 2) float (NaN where MediaPipe found no
person), ``visibility`` (F, 33) float.
"""

from __future__ import annotations

import json
import sys

import cv2
import numpy as np


def main(argv) -> int:
    video, boxes_path, out = argv
    import mediapipe as mp

    boxes = {int(k): v for k, v in json.load(open(boxes_path)).items()}
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1, min_detection_confidence=0.5)
    cap = cv2.VideoCapture(video)
    frames, lms, vis = [], [], []
    i = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if i in boxes:
            x0, y0, x1, y1 = (int(round(v)) for v in boxes[i])
            h, w = img.shape[:2]
            x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
            lm = np.full((33, 2), np.nan)
            vv = np.zeros(33)
            if x1 - x0 > 8 and y1 - y0 > 8:
                crop = np.ascontiguousarray(img[y0:y1, x0:x1, ::-1])
                res = pose.process(crop)
                if res.pose_landmarks is not None:
                    for k, p in enumerate(res.pose_landmarks.landmark):
                        lm[k] = (x0 + p.x * (x1 - x0), y0 + p.y * (y1 - y0))
                        vv[k] = p.visibility
            frames.append(i)
            lms.append(lm)
            vis.append(vv)
        i += 1
    cap.release()
    np.savez(out, frames=np.array(frames, int), landmarks=np.array(lms).reshape(-1, 33, 2),
             visibility=np.array(vis).reshape(-1, 33))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
