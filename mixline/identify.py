"""Product identification from the light screen's (width, height) measurement."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixline.config import Catalogue, Product


class IdentificationError(ValueError):
    """No product type, or more than one, matches a light-screen measurement.

    nearest: [(name, distance_mm)] of the closest types, nearest first.
    """

    def __init__(self, message: str, nearest: list[tuple[str, float]]) -> None:
        super().__init__(message)
        self.nearest = nearest


@dataclass(frozen=True)
class Match:
    """The identified type and how far the measurement is from its nominal size, mm."""

    product: Product
    d_width_mm: float
    d_height_mm: float

    @property
    def distance_mm(self) -> float:
        return float(np.hypot(self.d_width_mm, self.d_height_mm))


def identify(catalogue: Catalogue, width_mm: float, height_mm: float, tolerance_mm: float) -> Match:
    """The one product type whose width and height both lie within ``tolerance_mm`` of
    the measured ones.

    Raises IdentificationError, naming the nearest types and their distances (the
    Euclidean distance in (width, height), mm), when none or several match.
    """
    if not (np.isfinite(width_mm) and np.isfinite(height_mm)) or width_mm <= 0 or height_mm <= 0:
        raise ValueError(f"light-screen sizes must be positive mm, got ({width_mm}, {height_mm})")
    if tolerance_mm <= 0:
        raise ValueError(f"tolerance_mm must be positive, got {tolerance_mm}")
    matches = sorted(
        (Match(p, width_mm - p.width_mm, height_mm - p.height_mm) for p in catalogue.products),
        key=lambda m: m.distance_mm,
    )
    inside = [
        m
        for m in matches
        if abs(m.d_width_mm) <= tolerance_mm and abs(m.d_height_mm) <= tolerance_mm
    ]
    if len(inside) == 1:
        return inside[0]
    nearest = [(m.product.name, round(m.distance_mm, 1)) for m in (inside or matches[:3])]
    listed = ", ".join(f"{n} at {d:g} mm" for n, d in nearest)
    measured = f"{width_mm:g} x {height_mm:g} mm (width x height)"
    if not inside:
        raise IdentificationError(
            f"no product type within {tolerance_mm:g} mm of {measured}; nearest: {listed}", nearest
        )
    raise IdentificationError(
        f"{len(inside)} product types within {tolerance_mm:g} mm of {measured}: {listed}; "
        "the catalogue or the tolerance must tell them apart",
        nearest,
    )


def check_distinguishable(catalogue: Catalogue, tolerance_mm: float) -> None:
    """ValueError naming the first two types one light-screen reading could match both of.

    A reading matches a type within tolerance_mm in width and in height, so two types are
    told apart only when their widths or their heights differ by more than twice that.
    """
    products = catalogue.products
    for i, a in enumerate(products):
        for b in products[i + 1 :]:
            dw, dh = abs(a.width_mm - b.width_mm), abs(a.height_mm - b.height_mm)
            if dw <= 2 * tolerance_mm and dh <= 2 * tolerance_mm:
                raise ValueError(
                    f"{a.name} and {b.name} differ by only {dw:g} mm in width and {dh:g} mm in "
                    f"height: a light-screen reading within {tolerance_mm:g} mm of both would "
                    "match both (types must differ by more than twice the tolerance)"
                )
