"""How each object of the textured style is painted: per face kind, the coloured quads of its parts.

Every colour and body texture (plain, band, two-tone, stripes) is drawn per object from the bank all
classes share (randomise.object_palette, bank_colour; the class's colour only without
Randomisation.object_colours); the class decides the layout of the parts alone: darker bottoms and
wheels, windows and lights for vehicles, clothes and heads for pedestrians, floors for buildings.
"""

from __future__ import annotations

import numpy as np

from sparc.synth.randomise import bank_colour, object_palette
from sparc.synth.world import PROP_CLASSES, Actor

_GLASS = (60, 50, 45)  # windows of every vehicle (seen dark from outside)
_LAMP = (220, 240, 250)
_PATTERNS = ("plain", "plain", "band", "two_tone", "stripes")  # the shared body textures


def palette(actor: Actor, rng: np.random.Generator, bank: bool) -> tuple[tuple[float, ...], ...]:
    """(body, secondary, trim, accent, dark) BGR of one object: from the bank every class shares with
    Randomisation.object_colours, else the class's colour and fixed greys."""
    if bank or actor.cls.detection_name in PROP_CLASSES:
        body, second, trim, accent = object_palette(rng, 4)
    else:
        body = tuple(float(c) for c in actor.cls.colour)
        second, trim, accent = (150.0, 150.0, 150.0), (90.0, 90.0, 90.0), (230.0, 230.0, 230.0)
    dark = tuple(float(c) for c in np.array(bank_colour(rng)) * 0.2 + 22.0)  # tyres, soles, bases
    return body, second, trim, accent, dark


def body_pattern(rng: np.random.Generator, second, accent) -> list[tuple]:
    """Extra body quads (a0, a1, b0, b1, BGR, lit) of one texture drawn from _PATTERNS."""
    kind = _PATTERNS[int(rng.integers(len(_PATTERNS)))]
    if kind == "band":
        b0 = float(rng.uniform(0.25, 0.75))
        return [(0.0, 1.0, b0, b0 + float(rng.uniform(0.05, 0.2)), accent, True)]
    if kind == "two_tone":
        return [(0.0, 1.0, 0.0, float(rng.uniform(0.3, 0.6)), second, True)]
    if kind == "stripes":
        n = int(rng.integers(2, 6))
        return [((2 * j + 0.5) / (2 * n), (2 * j + 1.5) / (2 * n), 0.0, 1.0, accent, True) for j in range(n)]
    return []


def object_parts(actor: Actor, rng: np.random.Generator, bank: bool = True) -> dict[str, list[tuple]]:
    """Per face kind ("side", "front", "back", "top"): (a0, a1, b0, b1, BGR, lit) quads, painted in order.
    a runs front to back (0..1) on the sides and right to left on front/back faces; b is height.
    Colours and body textures come from one bank for every class (palette, body_pattern); only the layout
    of the parts (wheels, windows, heads, bands) follows the class."""
    name = actor.cls.detection_name
    body, second, trim, accent, dark = palette(actor, rng, bank)
    body = tuple(float(np.clip(c * rng.uniform(0.85, 1.1), 0, 255)) for c in body)
    full = (0.0, 1.0, 0.0, 1.0)
    texture = body_pattern(rng, second, accent)
    if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
        low = 0.28 if name == "trailer" else 0.2
        side = [(*full, body, True), *texture, (0.0, 1.0, 0.0, low, dark, True)]
        end = [(*full, body, True), (0.0, 1.0, 0.0, low * 0.8, dark, True)]
        if name == "car":
            side.append((0.2, 0.78, 0.6, 0.88, _GLASS, False))
            front = end + [(0.08, 0.92, 0.62, 0.9, _GLASS, False), (0.05, 0.2, 0.38, 0.48, _LAMP, False),
                           (0.8, 0.95, 0.38, 0.48, _LAMP, False)]  # fmt: skip
            back = end + [(0.1, 0.9, 0.62, 0.88, _GLASS, False), (0.05, 0.22, 0.4, 0.5, (30, 30, 200), False),
                          (0.78, 0.95, 0.4, 0.5, (30, 30, 200), False)]  # fmt: skip
        elif name == "bus":
            side.append((0.04, 0.96, 0.45, 0.85, _GLASS, False))
            front = end + [(0.05, 0.95, 0.35, 0.9, _GLASS, False)]
            back = end + [(0.15, 0.85, 0.6, 0.85, _GLASS, False)]
        elif name == "trailer":
            front, back = end, end + [(0.46, 0.54, low, 1.0, tuple(0.8 * c for c in body), True)]
        else:  # a cab in front of a cargo box / a machine
            cab = 0.22 if name == "truck" else 0.38
            if name == "truck":
                side.append((cab + 0.02, 1.0, low, 1.0, second, True))
            side.append((0.02, cab - 0.04, 0.55, 0.88, _GLASS, False))
            front = end + [(0.08, 0.92, 0.55, 0.88, _GLASS, False)]
            back = end + ([(0.0, 1.0, low, 1.0, second, True)] if name == "truck" else [])
        return {"side": side, "front": front, "back": back, "top": [(*full, body, True)]}
    if name in ("pedestrian", "bicycle", "motorcycle"):
        shirt, trousers, skin = body, second, trim
        if name == "pedestrian":
            q = [(0.15, 0.85, 0.0, 0.47, trousers, True), (0.0, 1.0, 0.47, 0.86, shirt, True),
                 (0.2, 0.8, 0.86, 1.0, skin, True)]  # fmt: skip
            return {"side": q, "front": q, "back": q, "top": [(0.2, 0.8, 0.2, 0.8, skin, True)]}
        frame = accent
        rider = abs(actor.speed) > 0.2
        side = [(0.0, 1.0, 0.0, 0.3, dark, True), (0.0, 1.0, 0.3, 0.55, frame, True)]
        if rider:
            side += [(0.3, 0.75, 0.55, 0.88, shirt, True), (0.4, 0.65, 0.88, 1.0, skin, True)]
        end = [(0.3, 0.7, 0.0, 0.55, frame, True)] + (
            [(0.0, 1.0, 0.55, 0.88, shirt, True), (0.3, 0.7, 0.88, 1.0, skin, True)] if rider else []
        )
        return {
            "side": side,
            "front": end,
            "back": end,
            "top": [(0.3, 0.7, 0.3, 0.7, shirt if rider else frame, True)],
        }
    if name == "traffic_cone":
        q = [(0.0, 1.0, 0.0, 0.07, dark, True), (0.15, 0.85, 0.07, 1.0, body, True), *texture]
        return {"side": q, "front": q, "back": q, "top": [(0.3, 0.7, 0.3, 0.7, body, True)]}
    if name == "barrier":
        q = [(*full, body, True), *texture, (0.0, 1.0, 0.0, 0.15, dark, True)]
        return {"side": q, "front": q, "back": q, "top": [(*full, body, True)]}
    # scenery and clutter
    if name == "building":
        floors = max(1, int(actor.dims[2] / 3.2))
        side = [(*full, body, True)]
        for f in range(floors):
            b0 = (f + 0.35) / floors
            side.append((0.05, 0.95, b0, b0 + 0.45 / floors, trim, False))
        return {
            "side": side,
            "front": side,
            "back": side,
            "top": [(*full, tuple(0.8 * c for c in body), True)],
        }
    if name == "tree":
        q = [(0.35, 0.65, 0.0, 0.45, dark, True), (-1.2, 2.2, 0.4, 1.0, body, True)]
        return {"side": q, "front": q, "back": q, "top": []}
    q = [(*full, body, True), *texture]
    return {"side": q, "front": q, "back": q, "top": [(*full, body, True)]}
