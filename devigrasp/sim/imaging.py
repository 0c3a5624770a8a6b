"""Turning masks, depth maps and RGB frames into pictures people can look at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def depth_to_bgr(depth: np.ndarray, near: float = 0.05, far: float = 3.0, scale: int = 4) -> np.ndarray:
    """Colour-mapped depth (near = warm, far = dark); invalid (NaN/0/inf) pixels black."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    norm = np.zeros(d.shape, np.uint8)
    norm[valid] = (255 * (1.0 - np.clip((d[valid] - near) / (far - near), 0, 1))).astype(np.uint8)
    img = cv2.applyColorMap(norm, cv2.COLORMAP_INFERNO)
    img[~valid] = 0
    return _upscale(img, scale)


def mask_to_bgr(mask: np.ndarray, scale: int = 4) -> np.ndarray:
    img = np.where(np.asarray(mask, bool)[..., None], np.uint8(255), np.uint8(30)) * np.ones(3, np.uint8)
    return _upscale(img.astype(np.uint8), scale)


def masked_depth_to_bgr(mask: np.ndarray, depth: np.ndarray, near=0.05, far=3.0, scale: int = 4) -> np.ndarray:
    """The policy's view: depth on the target mask only."""
    d = np.where(np.asarray(mask, bool), depth, np.nan)
    return depth_to_bgr(d, near, far, scale)


def _upscale(img: np.ndarray, scale: int) -> np.ndarray:
    if scale == 1:
        return img
    return cv2.resize(img, (img.shape[1] * scale, img.shape[0] * scale), interpolation=cv2.INTER_NEAREST)


def write_png(path: Path, image_bgr_or_rgb: np.ndarray, rgb: bool = False) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = cv2.cvtColor(image_bgr_or_rgb, cv2.COLOR_RGB2BGR) if rgb else image_bgr_or_rgb
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path


def label(img_bgr: np.ndarray, text: str) -> np.ndarray:
    out = img_bgr.copy()
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
