"""On-the-fly augmentation of image batches with their corner labels (kornia).

Geometry: a random rotation about the image centre, a scale and a shift, applied to the
image (kornia warp_affine, pixel centres at integers, as OpenCV) and to the labels with
the same 2x3 matrix; corners pushed out of the image become visibility 0. None of it
mirrors the image, so no label changes which physical corner it is. A horizontal flip
(off by default) mirrors the product itself, a unit that does not exist: it swaps
TL <-> TR and BL <-> BR so that the labels stay the physical corners of that mirror image.
Photometric: brightness, contrast, Gaussian noise and blur.
"""

from __future__ import annotations

import math

import kornia
import torch

from train.config import AugmentConfig

#: Which label each corner takes under a horizontal flip: TL <-> TR, BR <-> BL.
FLIP_ORDER = [1, 0, 3, 2]


def affine_matrices(
    batch: int, width: int, height: int, p: AugmentConfig, gen: torch.Generator
) -> torch.Tensor:
    """(B, 2, 3) random similarity transforms about the image centre, pixels -> pixels."""
    u = torch.rand(batch, 4, generator=gen, dtype=torch.float64)
    angle = torch.deg2rad((2 * u[:, 0] - 1) * p.rotation_deg)
    scale = p.scale[0] + (p.scale[1] - p.scale[0]) * u[:, 1]
    shift = (2 * u[:, 2:] - 1) * p.shift_frac * torch.tensor([width, height], dtype=torch.float64)
    c = torch.tensor([(width - 1) / 2, (height - 1) / 2], dtype=torch.float64)
    cos, sin = scale * torch.cos(angle), scale * torch.sin(angle)
    A = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
    t = c + shift - (A @ c)
    return torch.cat([A, t[..., None]], dim=-1)


def transform_keypoints(kp: torch.Tensor, M: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(B, 4, 3) labels through (B, 2, 3) matrices; those leaving the image get visibility 0."""
    uv = kp[..., :2].double() @ M[:, :, :2].transpose(1, 2) + M[:, None, :, 2]
    inside = (uv[..., 0] >= -0.5) & (uv[..., 0] <= width - 0.5)
    inside &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= height - 0.5)
    vis = torch.where(inside, kp[..., 2], torch.zeros_like(kp[..., 2]))
    uv = torch.where((vis > 0)[..., None], uv, torch.zeros_like(uv))
    return torch.cat([uv.to(kp.dtype), vis[..., None]], dim=-1)


def hflip(images: torch.Tensor, kp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror left-right: u -> W - 1 - u, and the corners swap names (FLIP_ORDER)."""
    w = images.shape[-1]
    out = kp.clone()
    shown = out[..., 2] > 0
    out[..., 0] = torch.where(shown, (w - 1) - out[..., 0], out[..., 0])
    return images.flip(-1), out[:, FLIP_ORDER]


def augment(
    images: torch.Tensor, keypoints: torch.Tensor, p: AugmentConfig, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """images (B, 1, H, W) in [0, 1], keypoints (B, 4, 3) -> augmented copies."""
    B, _, H, W = images.shape
    M = affine_matrices(B, W, H, p, gen)
    out = kornia.geometry.transform.warp_affine(
        images, M.to(images.dtype), dsize=(H, W), align_corners=True, padding_mode="zeros"
    )
    kp = transform_keypoints(keypoints, M, W, H)
    if p.flip:
        flip = torch.rand(B, generator=gen) < 0.5
        if flip.any():
            fi, fk = hflip(out[flip], kp[flip])
            out, kp = out.clone(), kp.clone()
            out[flip], kp[flip] = fi, fk
    u = torch.rand(B, 4, generator=gen)
    gain = p.contrast[0] + (p.contrast[1] - p.contrast[0]) * u[:, 0]
    mean = out.mean(dim=(1, 2, 3), keepdim=True)
    out = (out - mean) * gain.view(B, 1, 1, 1) + mean
    out = out + ((2 * u[:, 1] - 1) * p.brightness).view(B, 1, 1, 1)
    sigma = p.blur_sigma_px[0] + (p.blur_sigma_px[1] - p.blur_sigma_px[0]) * u[:, 2]
    if float(sigma.max()) > 0.05:
        k = 2 * math.ceil(3 * float(sigma.max())) + 1
        s = sigma.clamp(min=1e-3).view(B, 1).repeat(1, 2)
        out = kornia.filters.gaussian_blur2d(out, (k, k), s)
    noise = torch.randn(out.shape, generator=gen) * (p.noise_std * u[:, 3]).view(B, 1, 1, 1)
    return (out + noise).clamp(0, 1), kp
