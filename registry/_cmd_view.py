"""``recogpose view OUT/``: write the viewer page of a track's output folder.

The page (``view.html``, docs/formats.md) is one self-contained HTML file that works offline:
the video frames beside the 3D skeleton on one timeline, the per-frame diagnostics and, where
ground truth exists, the error curves. ``recogpose track`` writes it already; this command
writes it again (after ``recogpose evaluate``, with other image settings, or for a folder from
an older recogpose).

Inside a published output folder the page is added with the folder's completion marker
updated (:func:`recogpose_core._outdir.add_to_output`), so the folder stays recogpose's; an
existing file is replaced only if it is a viewer page recogpose wrote, or with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from recogpose_core import ConfigError, InputError, read_track
from recogpose_core.io import add_to_output, read_output_marker, write_bytes_atomic
from recogpose_core.pipeline import draw_overlay_frames, viewer_labels
from recogpose_core.pipeline import VIEWER_FILE, VIEWER_SIGNATURE, FrameStrip, read_frame_table, viewer_html

__all__ = ["register", "run"]

ERRORS_FILES = ("eval/errors.csv", "errors.csv")
"""Where the per-frame errors against ground truth are looked for in a track folder, in order
(``recogpose evaluate``'s default output, the demo's)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "view",
        help="write the viewer page (view.html) of a track folder",
        description="Write one self-contained HTML page (no network needed; open it in any browser) "
        "showing a track: the video beside the 3D skeleton on one timeline (play, scrub, left/right keys; "
        "drag the skeleton to rotate it), the per-frame diagnostics and, where ground truth exists, the "
        "2D/3D error curves. Reads OUT/track.json, OUT/diagnostics.csv, the overlay video OUT/overlay.mp4 "
        "(else the video named in the track, with the skeleton drawn) and OUT/eval/errors.csv (as "
        "`recogpose evaluate` writes it) or OUT/errors.csv. Long videos are embedded with a stride (the "
        "page says which frames it shows); a page stays below 30 MB. Prints the page's path.",
    )
    p.add_argument("folder", metavar="OUT", help="output folder of `recogpose track` (or `recogpose demo`)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help=f"the page to write (default: OUT/{VIEWER_FILE}; listed in the folder's completion marker)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace FILE even if it is not a viewer page recogpose wrote")
    p.add_argument("--width", type=int, default=480, metavar="PX",
                   help="width of the embedded video images (default 480)")
    p.add_argument("--max-images", type=int, default=500, metavar="N",
                   help="most embedded video images (default 500; longer videos are shown every k-th frame)")
    p.add_argument("--open", action="store_true", help="open the page in a web browser, if there is one")
    p.set_defaults(func=run)


def _is_viewer_page(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    return VIEWER_SIGNATURE.encode("utf-8") in head


def _check_target(target: Path, *, overwrite: bool) -> bool:
    """Whether the page goes into a published folder (listed in its marker); raises when refused."""
    if target.is_dir():
        raise ConfigError(f"--out {target} is a folder; name the page to write, e.g. --out {target / VIEWER_FILE}")
    marker = read_output_marker(target.parent)
    if target.exists() and not overwrite:
        listed = marker is not None and target.name in marker["files"]
        if not (listed or _is_viewer_page(target)):
            raise ConfigError(f"{target} exists and is not a viewer page recogpose wrote; pass --overwrite to "
                              f"replace it, or choose another --out")
    return marker is not None


def _track_source(track_path: Path) -> dict | None:
    """``extra.source`` of a track file (the video and library it was computed from), if any."""
    try:
        extra = json.loads(track_path.read_text(encoding="utf-8")).get("extra")
    except (OSError, ValueError, AttributeError):
        return None
    source = extra.get("source") if isinstance(extra, dict) else None
    return source if isinstance(source, dict) else None


def _frame_strip(folder: Path, track, source: dict | None, *, width: int, max_images: int) -> FrameStrip | None:
    """The page's video images: the overlay video, else the source video with the skeleton drawn."""
    from recogpose_core.io import read_video

    strip = FrameStrip(len(track), max_width=width, max_images=max_images)
    overlay = folder / "overlay.mp4"
    if overlay.is_file():
        for fr in read_video(overlay):
            strip.add(fr.index, fr.image)
        return strip
    video = Path(str(source.get("video"))) if source and source.get("video") else None
    if video is None or not video.is_file():
        return None
    draw_overlay_frames(track, read_video(video), strip=strip)
    return strip


def run(args: argparse.Namespace) -> int:
    folder = Path(args.folder)
    if not folder.is_dir():
        raise InputError(f"{args.folder} is not a folder; give the output folder of `recogpose track`")
    track_path = folder / "track.json"
    if not track_path.is_file():
        raise InputError(f"{args.folder} has no track.json; give the output folder of `recogpose track` "
                         f"(or `recogpose demo`)")
    if args.width < 16:
        raise ConfigError(f"--width must be >= 16 px, got {args.width}")
    if args.max_images < 1:
        raise ConfigError(f"--max-images must be >= 1, got {args.max_images}")
    target = Path(args.out) if args.out else folder / VIEWER_FILE
    published = _check_target(target, overwrite=args.overwrite)
    track = read_track(track_path)
    source = _track_source(track_path)
    diag = folder / "diagnostics.csv"
    errors = next((folder / e for e in ERRORS_FILES if (folder / e).is_file()), None)
    page = viewer_html(
        track,
        frames=_frame_strip(folder, track, source, width=args.width, max_images=args.max_images),
        diagnostics=read_frame_table(diag, index_column="index") if diag.is_file() else None,
        errors=read_frame_table(errors, index_column="frame") if errors is not None else None,
        **viewer_labels(source),
    ).encode("utf-8")
    if published:
        add_to_output(target.parent, target.name, page)
    else:
        write_bytes_atomic(target, page)
    print(target)
    if args.open:
        _open_in_browser(target)
    return 0


def _open_in_browser(page: Path) -> None:
    import webbrowser

    try:
        opened = webbrowser.open(page.resolve().as_uri())
    except webbrowser.Error:
        opened = False
    if not opened:
        print(f"no web browser found; open {page} in one")
