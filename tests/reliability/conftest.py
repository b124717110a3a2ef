"""Fixtures of the hostile-input catalogue (docs/reliability.md); helpers in rel_catalogue.py.

Test modules import the helpers with ``from rel_catalogue import ...`` (``conftest`` is not a
unique module name: tests/registry has one too).
"""

from __future__ import annotations

import pytest
from rel_catalogue import SMALL_CONFIG, main, make_walk_video


@pytest.fixture(scope="session")
def rel_ws(tmp_path_factory):
    """A read-only workspace shared by the catalogue: the small library, its config, a video.

    Keys: ``root``, ``cfg`` (the small config), ``lib`` (built library), ``video`` (160x120 AVI,
    10 empty frames then 3 with the person), ``empty_video`` (12 frames, nobody). Cases must
    not write into it: copy what they change into their own ``tmp_path``.
    """
    root = tmp_path_factory.mktemp("reliability_ws")
    cfg = root / "small.toml"
    cfg.write_text(SMALL_CONFIG)
    lib = root / "lib"
    assert main(["library", "build", "--config", str(cfg), "--out", str(lib), "--quiet"]) == 0
    video = root / "walk.avi"
    make_walk_video(video, n_empty=10, n_person=3)
    empty_video = root / "empty.avi"
    make_walk_video(empty_video, n_empty=12, n_person=0, seed=1)
    return {"root": root, "cfg": cfg, "lib": lib, "video": video, "empty_video": empty_video}
