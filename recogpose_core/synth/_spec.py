"""Parameters of one synthetic evaluation clip (:class:`SynthSpec`)."""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
import pydantic
from pydantic import Field

__all__ = ["SynthSpec"]


class SynthSpec(pydantic.BaseModel):
    """Everything that defines a synthetic clip; the same spec and motion give the same clip.

    Fields left ``None`` are drawn from ``seed`` within the documented realistic range by
    :meth:`resolved` (HumanEva-like: 656x490, focal 750-950 px, distance 3-6 m, pitch
    3-10 degrees). The resolved spec is stored in ``gt.json`` so a clip is fully described
    by its files.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, validate_default=True)

    seed: int = Field(0, ge=0, description="Seed of every random choice (camera, outfit, noise).")
    fps: float = Field(60.0, gt=0, description="Output frame rate; the mocap is resampled to it.")
    start_s: float = Field(0.0, ge=0, description="Start time in the mocap clip (s).")
    duration_s: Optional[float] = Field(3.0, gt=0, description="Length (s); None = to the end of the clip.")
    image_size: tuple[int, int] = Field((656, 490), description="(width, height) in pixels.")
    focal_px: Optional[float] = Field(None, gt=0, description="Focal length (px) at 656 px width; None: U(750, 950). Scaled with the width.")
    principal_offset_px: Optional[tuple[float, float]] = Field(
        None, description="Principal point minus image centre (px); None: U(-8, 8) each.")
    distance_m: Optional[float] = Field(None, ge=3.0, le=6.0, description="Camera to path centre along the optical axis (m); None: U(3.5, 5.5).")
    pitch_deg: Optional[float] = Field(None, ge=0.0, le=15.0, description="Downward camera tilt (deg); None: U(3, 10).")
    pan_deg: Optional[float] = Field(
        None, ge=-20.0, le=20.0, description="Camera turned left by this angle from the path centre, which then appears right of the image centre (deg); None: U(-6, 6).")
    camera_yaw_deg: Optional[float] = Field(None, description="World bearing of the camera from the path centre (deg, facing convention); None: U(-180, 180).")
    heading_deg: Optional[float] = Field(
        None, description="Initial walking direction relative to the camera (0 = towards it, 90 = to image right); None: U(-180, 180).")
    subject_scale: Optional[float] = Field(
        None, ge=0.8, le=1.25, description="Uniform scale of the mocap subject (skeleton and path) so the actor is taller "
        "or shorter than the library's median training height (section 3.3's systematic error); None: U(0.93, 1.07).")
    proportions: Optional[tuple[float, float, float]] = Field(
        None, description="Scale of the actor's (trunk, arm, leg) bones relative to the mocap skeleton's, after "
        "subject_scale (trunk: pelvis -> thorax -> neck -> head; arm: shoulder to hand; leg: hip to toe), so "
        "the actor's proportions differ from the library's; each 0.85-1.15; None: U(0.93, 1.07) each.")
    turn_radius_m: Optional[float] = Field(
        2.5, gt=0.5, description="Radius of the circle the straight mocap path is bent onto (m); None = straight path.")
    turn: Literal["left", "right"] = Field("left", description="Direction of the turn along the circle.")
    noise_sigma: float = Field(3.0, ge=0, description="Std of the Gaussian sensor noise (grey levels of 255).")
    flicker: float = Field(0.03, ge=0, le=0.3, description="Amplitude of the global illumination flicker (relative gain).")
    shadow_strength: float = Field(0.55, ge=0, le=1, description="Darkening of the plate at the shadow's core.")
    shadow_blur_px: float = Field(9.0, ge=0, description="Gaussian blur of the ground shadow (px at 656 px width).")
    optics_blur_px: float = Field(0.6, ge=0, description="Gaussian lens blur of the whole frame (px).")
    codec: Literal["mp4v", "MJPG"] = Field("mp4v", description="Lossy video codec (mp4v -> video.mp4, MJPG -> video.avi).")
    background: Optional[str] = Field(
        None, description="Background plate image path; None = the bundled vtest.avi median plate.")

    @pydantic.field_validator("proportions")
    @classmethod
    def _check_proportions(cls, v):
        if v is not None and not all(0.85 <= x <= 1.15 for x in v):
            raise ValueError(f"proportions must be three bone scales in [0.85, 1.15], got {v}")
        return v

    @pydantic.field_validator("image_size")
    @classmethod
    def _check_size(cls, v):
        if v[0] < 32 or v[1] < 32 or v[0] % 2 or v[1] % 2:
            raise ValueError("image_size must be even and at least 32x32 pixels (video codecs need even sizes)")
        return v

    def resolved(self) -> "SynthSpec":
        """A copy with every ``None`` camera/path field drawn from :attr:`seed`."""
        rng = np.random.default_rng([self.seed, 20080623])
        draws = {
            "focal_px": float(rng.uniform(750.0, 950.0)),
            "principal_offset_px": (float(rng.uniform(-8, 8)), float(rng.uniform(-8, 8))),
            "distance_m": float(rng.uniform(3.5, 5.5)),
            "pitch_deg": float(rng.uniform(3.0, 10.0)),
            "camera_yaw_deg": float(rng.uniform(-180.0, 180.0)),
            "pan_deg": float(rng.uniform(-6.0, 6.0)),
            "heading_deg": float(rng.uniform(-180.0, 180.0)),
            "subject_scale": float(rng.uniform(0.93, 1.07)),
            "proportions": tuple(float(x) for x in rng.uniform(0.93, 1.07, size=3)),
        }
        update = {k: v for k, v in draws.items() if getattr(self, k) is None}
        return self.model_copy(update=update)

    def intrinsics(self) -> np.ndarray:
        """``K`` (3, 3) of the resolved spec (focal scaled from 656 px to the image width)."""
        s = self if self.focal_px is not None and self.principal_offset_px is not None else self.resolved()
        w, h = self.image_size
        f = s.focal_px * w / 656.0
        ox, oy = s.principal_offset_px
        return np.array([[f, 0.0, (w - 1) / 2.0 + ox * w / 656.0],
                         [0.0, f, (h - 1) / 2.0 + oy * w / 656.0],
                         [0.0, 0.0, 1.0]])
