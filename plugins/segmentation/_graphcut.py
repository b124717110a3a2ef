"""Minimum graph cut of the segmentation energy, eq 6 (PyMaxflow).

.. math::

    E(L) = \\sum_{p: L(p)=1} \\Delta_{FG} + \\sum_{p: L(p)=0} \\Delta(p)
           + \\nu \\sum_{\\{p,q\\}} C(p, q) [L(p) \\ne L(q)]

The pairwise sum runs over unordered neighbour pairs, each once (the usual MRF convention).
The paper's diagonal weight 0.3204 = (2 - sqrt 2) / (2 sqrt 2 - 1) solves
``1 + 2c = (2 + c) / sqrt 2``: a straight boundary cuts one 4-edge and two diagonals per unit
length, and a 45-degree staircase was counted as two 4-edges and *one* diagonal per sqrt 2.
Counted exactly, the staircase cuts two diagonals per step, so with 0.3204 a 45-degree
boundary costs (2 + 2c) / (sqrt 2 (1 + 2c)) = 1.14 times a straight one per unit length
(c = 1/sqrt 2 would equalize them); the paper's value is kept (``diagonal_c``) and the
test suite measures both.

Graph: one node per pixel; the source side is background, the sink side foreground
(``get_grid_segments`` True). Terminal capacities: source -> p = Delta_FG (cut, hence paid,
when p is foreground), p -> sink = Delta(p) (paid when p is background). Grid edges: right
and down with ``nu * C`` (C = 1, or ``edge_c`` where the frame has an edge the background
lacks, :func:`neighbour_weights`), both diagonals with ``nu * diagonal_c``.

Region of interest
------------------
A foreground component that contains no pixel with Delta > Delta_FG can be flipped to
background without raising E (its unary terms do not rise, its boundary terms vanish), so
some minimizer has every foreground component meeting ``S = {Delta > Delta_FG}``; in
particular an empty S gives exactly the empty mask. More: flipping a whole foreground
component X to background changes E by ``sum_X (Delta - Delta_FG) - nu cut(X)``, and any
finite region away from the image edge cuts at least four 4-edges and four diagonals
(a region at a corner: two and one), so an optimal X has
``sum_{X & S} (Delta - Delta_FG) >= B = nu (4 C_min + 4 C_diag)``. Isolated noise pixels
fail this; the seeds are the pixels of S whose ``seed_window`` x ``seed_window``
neighbourhood holds at least B of excess (exact for components that fit in the window;
larger ones are made of such seeds in practice). :func:`graph_cut` cuts only the connected
components of the seeds dilated by ``roi_margin`` pixels, each on its own small grid with
everything outside it fixed to background (only the free pixels become graph nodes). If a
component's cut reaches the edge of its region (the constraint may be active), that region
alone is grown by the margin, doubled each time, and cut again (up to three times; if it
would meet another component, or still touches, the full frame is cut). The test suite checks equality with the
full-frame cut.
"""

from __future__ import annotations

import cv2
import maxflow
import numpy as np

__all__ = ["neighbour_weights", "graph_cut", "graph_cut_full"]

_RIGHT = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]])
_DOWN = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]])
_DIAG = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 1]])
_MAX_GROW = 3
_RING = np.ones((3, 3), np.uint8)
_FEW_COMPONENTS = 8  # up to this many, bounding boxes one by one (_components)


def neighbour_weights(
    intensity: np.ndarray, background: np.ndarray, *, tau: float, edge_c: float
) -> tuple[np.ndarray, np.ndarray]:
    """Connection strengths C(p, q) of the 4-neighbours (section 2.1, after eq 6).

    ``C = edge_c`` where ``|I(p) - I(q)| - |mu(p) - mu(q)| > tau`` (an edge in the frame that
    the background model lacks), else 1.

    Parameters
    ----------
    intensity : ndarray of shape (H, W), float32
        Frame intensity I (unit value V).
    background : ndarray of shape (H, W), float32
        Background model mean of the same plane, mu.
    tau : float
    edge_c : float
        Reduced C in [0, 1].

    Returns
    -------
    c_right, c_down : ndarray of shape (H, W), float32
        ``c_right[y, x]`` = C((y, x), (y, x+1)); last column 0 (no neighbour).
        ``c_down[y, x]`` = C((y, x), (y+1, x)); last row 0.
    """
    if intensity.shape != background.shape or intensity.ndim != 2:
        raise ValueError(f"neighbour_weights: shapes {intensity.shape} and {background.shape} must be equal (H, W)")
    c_right = np.zeros(intensity.shape, np.float32)
    c_down = np.zeros(intensity.shape, np.float32)
    one, red = np.float32(1.0), np.float32(edge_c)
    d = np.abs(intensity[:, 1:] - intensity[:, :-1]) - np.abs(background[:, 1:] - background[:, :-1])
    c_right[:, :-1] = np.where(d > tau, red, one)
    d = np.abs(intensity[1:] - intensity[:-1]) - np.abs(background[1:] - background[:-1])
    c_down[:-1] = np.where(d > tau, red, one)
    return c_right, c_down


def _cut(delta, fixed_bg, c_right, c_down, *, delta_fg, nu, diagonal_c) -> np.ndarray:
    """Exact minimizer of eq 6 on one rectangular grid (``add_grid_*``); ``fixed_bg`` forced to 0."""
    n = delta.size
    g = maxflow.Graph[float](n, 4 * n)  # reserve: avoids re-allocation while adding edges
    nodes = g.add_grid_nodes(delta.shape)
    g.add_grid_edges(nodes, weights=nu * c_right, structure=_RIGHT, symmetric=True)
    g.add_grid_edges(nodes, weights=nu * c_down, structure=_DOWN, symmetric=True)
    if diagonal_c > 0:
        g.add_grid_edges(nodes, weights=nu * diagonal_c, structure=_DIAG, symmetric=True)
    cap_source = np.full(delta.shape, float(delta_fg))
    if fixed_bg is not None:
        # a foreground cost above Delta_FG plus every edge at the pixel: background (source
        # side) in every minimum cut; a moderate value keeps the solver's residuals balanced
        cap_source[fixed_bg] = delta_fg + nu * (4.0 + 4.0 * diagonal_c) + 1.0
    g.add_grid_tedges(nodes, cap_source, delta.astype(np.float64))
    g.maxflow()
    return g.get_grid_segments(nodes)


def graph_cut_full(delta, c_right, c_down, *, delta_fg: float, nu: float, diagonal_c: float) -> np.ndarray:
    """Minimizer of eq 6 over the whole frame (reference for :func:`graph_cut`).

    Parameters
    ----------
    delta : ndarray of shape (H, W), float32
        Composite scaled deviation (eq 5).
    c_right, c_down : ndarray of shape (H, W), float32
        From :func:`neighbour_weights`.
    delta_fg, nu, diagonal_c : float

    Returns
    -------
    ndarray of shape (H, W), bool
        True = foreground.
    """
    return _cut(delta, None, c_right, c_down, delta_fg=delta_fg, nu=nu, diagonal_c=diagonal_c)


def _cut_region(delta, inside, c_right, c_down, *, delta_fg, nu, diagonal_c, near_fixed=None) -> np.ndarray:
    """Minimizer of eq 6 on a window where only ``inside`` pixels are free (rest background).

    Only the free pixels become graph nodes (``add_nodes`` / ``add_edges``); an edge to a
    pixel whose label is fixed turns into a terminal cost of the free end
    (:func:`_fixed_neighbour_costs`, on the free pixels next to a fixed one only). A free pixel
    is additionally fixed to foreground when ``Delta - Delta_FG`` exceeds the sum of all its
    edge capacities (it is foreground in every minimum cut). ``near_fixed``: the pixels with a
    pixel outside ``inside`` among their 8 neighbours or themselves (computed when None).
    """
    h, w = delta.shape
    if near_fixed is None:
        near_fixed = _near(~inside)
    sure_fg = inside & (delta - delta_fg > nu * (4.0 + 4.0 * diagonal_c))
    free = inside & ~sure_fg
    n = int(np.count_nonzero(free))
    out = sure_fg.copy()
    if n == 0:
        return out
    idx = np.full((h, w), -1, np.int32)
    idx[free] = np.arange(n, dtype=np.int32)
    ii, jj, ww = [], [], []
    diag = nu * diagonal_c
    # (p slice, q slice, capacity) for right, down, down-right, down-left neighbours
    pairs = (
        ((slice(None), slice(0, w - 1)), (slice(None), slice(1, w)), nu * c_right[:, : w - 1]),
        ((slice(0, h - 1), slice(None)), (slice(1, h), slice(None)), nu * c_down[: h - 1, :]),
        ((slice(0, h - 1), slice(0, w - 1)), (slice(1, h), slice(1, w)), diag),
        ((slice(0, h - 1), slice(1, w)), (slice(1, h), slice(0, w - 1)), diag),
    )
    for k, (ps, qs, cap) in enumerate(pairs):
        both = free[ps] & free[qs]
        ii.append(idx[ps][both])
        # a free right neighbour is the next node (raster order); the diagonals share one capacity
        jj.append(ii[-1] + np.int32(1) if k == 0 else idx[qs][both])
        ww.append(np.full(ii[-1].size, cap, np.float64) if k >= 2 else np.asarray(cap, np.float64)[both])
    # terminal costs of the free pixels: foreground Delta_FG, background Delta, plus the edges
    # to fixed background (paid when foreground) and to fixed foreground (paid when background)
    src = np.full(n, np.float64(delta_fg))
    snk = delta[free].astype(np.float64)
    _fixed_neighbour_costs(src, ~inside, free & near_fixed, idx, c_right, c_down, nu=nu, diag=diag)
    if out.any():  # (usually no fixed foreground: then no edge to it)
        _fixed_neighbour_costs(snk, sure_fg, free & _near(sure_fg), idx, c_right, c_down, nu=nu, diag=diag)
    g = maxflow.Graph[float](n, sum(a.size for a in ii))
    nodes = g.add_nodes(n)  # 0 .. n-1 (a new graph): the node ids are the indices themselves
    for i, j, c in zip(ii, jj, ww):
        # direction by direction: the same edges in the same order as one call on their
        # concatenation (add_edges adds them one after the other), without the copies; the
        # int32 indices as they are (no int64 gathers that add_edges converts back)
        if i.size:
            g.add_edges(i, j, c, c)
    g.add_grid_tedges(nodes, src, snk)
    g.maxflow()
    out[free] = g.get_grid_segments(nodes)
    return out


# the 8 neighbours (dy, dx) in the order their edges' costs are added to a free pixel's
# terminal: right, left, down, up, down-right, up-left, down-left, up-right
_NEIGHBOUR_ORDER = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, -1), (1, -1), (-1, 1))


def _near(fixed: np.ndarray) -> np.ndarray:
    """The pixels of a window with a ``fixed`` pixel among their 8 neighbours or themselves
    (pixels outside the window count as not fixed)."""
    return cv2.dilate(fixed.view(np.uint8), _RING).view(bool)


def _fixed_neighbour_costs(cost, fixed, near, idx, c_right, c_down, *, nu, diag) -> None:
    """Add to ``cost`` (one value per free pixel) the capacity of each edge to a ``fixed`` pixel.

    The same sums, bit for bit, as adding the edge capacities in place over the whole window
    direction by direction (right, left, down, up, down-right, up-left, down-left, up-right;
    a 4-edge's capacity ``nu * C`` in float32, then float64): the adds run in that order at the
    free pixels with a fixed 8-neighbour, adding 0.0 (exact: no cost is -0) for the neighbours
    that are not fixed; every other free pixel adds nothing. Neighbours outside the window are
    not neighbours.

    Parameters
    ----------
    cost : ndarray of shape (n,), float64
        Per free pixel (raster order), updated in place.
    fixed : ndarray of shape (h, w), bool
        The pixels whose edges turn into terminal costs.
    near : ndarray of shape (h, w), bool
        The free pixels with a fixed 8-neighbour (free ``&`` :func:`_near` of ``fixed``), or
        any set of free pixels holding them (the others add 0.0).
    idx : ndarray of shape (h, w), int32
        Node number of each free pixel (raster order), -1 elsewhere.
    c_right, c_down : ndarray of shape (h, w), float32
        4-neighbour strengths (:func:`neighbour_weights`).
    nu, diag : float
        Edge scale and the diagonal capacity ``nu * diagonal_c``.
    """
    h, w = near.shape
    f = np.flatnonzero(near)
    if f.size == 0:
        return
    pad = np.zeros((h + 2, w + 2), bool)  # the window's fixed pixels, none around it
    pad[1:-1, 1:-1] = fixed
    at = f + 2 * (f // w) + (w + 3)  # (y + 1, x + 1) in the padded window
    hit = pad.ravel()[at + np.array([dy * (w + 2) + dx for dy, dx in _NEIGHBOUR_ORDER])[:, None]]
    # the capacities: the 4-edges' of the pixel (right, down) or of its left / upper neighbour
    # (where that is no pixel of the window, hit is False and the value unused)
    four = np.empty((4, f.size), np.float32)
    c_right.ravel().take(f, out=four[0])
    c_right.ravel().take(f - 1, out=four[1])
    c_down.ravel().take(f, out=four[2])
    c_down.ravel().take(f - w, out=four[3])
    caps = np.empty((8, f.size))
    caps[:4] = nu * four
    caps[4:] = diag
    terms = np.where(hit, caps, 0.0)
    node = idx.ravel()[f]
    acc = cost[node]
    for t in terms:
        acc += t
    cost[node] = acc


def _surely_empty(excess, inside, c_right, c_down, *, nu, diagonal_c, at_edge) -> bool:
    """Whether the cut of a region is empty for certain, without cutting it.

    Labelling a nonempty set X of the region's free pixels foreground instead of none changes
    E by ``nu cut(X) - sum_X (Delta - Delta_FG)``, and the sum is at most the region's whole
    excess. X cuts at least four 4-edges and four diagonals (at the image edge two and one),
    each 4-edge at least ``nu`` times the window's smallest C: when the whole excess is below
    that, every nonempty X raises E and the unique minimizer is the empty labelling (a
    relative margin of 1e-6 keeps the max-flow's rounding out of it). The regions of noise
    that the seed test lets through are mostly such.

    Parameters
    ----------
    excess : ndarray of shape (h, w), float32
        ``max(Delta - Delta_FG, 0)`` of the region's window.
    inside : ndarray of shape (h, w), bool
        The region's free pixels.
    c_right, c_down : ndarray of shape (h, w), float32
        The window's 4-neighbour strengths (:func:`neighbour_weights`).
    nu, diagonal_c : float
    at_edge : bool
        The window meets the image edge.

    Returns
    -------
    bool
    """
    h, w = excess.shape
    c_min = min(float(c_right[:, : w - 1].min()) if w > 1 else 1.0, float(c_down[: h - 1].min()) if h > 1 else 1.0)
    bound = nu * (2.0 * c_min + diagonal_c) if at_edge else nu * (4.0 * c_min + 4.0 * diagonal_c)
    return float(excess[inside].sum(dtype=np.float64)) < bound * (1.0 - 1e-6)


def _components(binary: np.ndarray) -> tuple[int, np.ndarray, list]:
    """8-connected components of a uint8 image and their bounding boxes.

    The same labels and boxes as ``cv2.connectedComponentsWithStats`` (its ``x, y, w, h``);
    with few components the boxes are ``cv2.boundingRect`` of each label: the labelling with
    the statistics costs about 5x the labelling alone (OpenCV 5, 2.9 against 0.5 ms at
    656x490), one comparison and bounding box per component much less.

    Parameters
    ----------
    binary : ndarray of shape (H, W), uint8

    Returns
    -------
    n : int
        Number of labels, the background 0 included.
    labels : ndarray of shape (H, W), int32
    boxes : list of n (x, y, w, h) tuples
        ``boxes[0]`` is not computed (None).
    """
    n, labels = cv2.connectedComponents(binary, connectivity=8, ltype=cv2.CV_32S)
    if n - 1 > _FEW_COMPONENTS:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8, ltype=cv2.CV_32S)
        return n, labels, [None] + [tuple(int(v) for v in stats[lab, :4]) for lab in range(1, n)]
    return n, labels, [None] + [cv2.boundingRect((labels == lab).view(np.uint8)) for lab in range(1, n)]


def graph_cut(
    delta: np.ndarray,
    weights,
    *,
    delta_fg: float,
    nu: float,
    diagonal_c: float,
    min_c: float = 1.0,
    roi_margin: int | None = 8,
    seed_window: int = 7,
    window_delta=None,
) -> np.ndarray:
    """Minimizer of eq 6, cut only around the likely foreground (see module docstring).

    Parameters
    ----------
    delta : ndarray of shape (H, W), float32
        Composite scaled deviation (eq 5).
    weights : callable ``(y0, y1, x0, x1) -> (c_right, c_down)``
        4-neighbour strengths C of a window (:func:`neighbour_weights` on the window), so
        only the windows that are cut pay for them.
    delta_fg, nu, diagonal_c : float
        Paper: 1.2, 3, 0.3204.
    min_c : float
        Smallest 4-neighbour C the weights can give (for the seed bound).
    roi_margin : int or None
        Dilation of the seeds in pixels; None cuts the full frame.
    seed_window : int
        Side of the square window of the seed test (odd; 1 keeps every pixel of S).
    window_delta : callable ``(y0, y1, x0, x1) -> ndarray (y1 - y0, x1 - x0) float32``, optional
        Delta of a window, for the windows that are cut; ``delta`` itself then needs to be
        exact only where Delta or ``delta`` exceeds ``delta_fg`` (the seed test sees only
        ``max(delta - delta_fg, 0)``). Default: the windows of ``delta``.

    Returns
    -------
    ndarray of shape (H, W), bool
    """
    if delta.ndim != 2:
        raise ValueError(f"graph_cut: delta must be (H, W), got {delta.shape}")
    h, w = delta.shape
    if window_delta is None:
        def window_delta(y0, y1, x0, x1):
            return delta[y0:y1, x0:x1]

    def full():
        cr, cd = weights(0, h, 0, w)
        return graph_cut_full(window_delta(0, h, 0, w), cr, cd, delta_fg=delta_fg, nu=nu, diagonal_c=diagonal_c)

    if roi_margin is None:
        return full()
    excess = delta - np.float32(delta_fg)
    # max(excess, 0) in place (one frame-size temporary fewer): OpenCV's threshold to zero is
    # numpy's maximum here (no NaN) at a quarter of the cost
    cv2.threshold(excess, 0.0, 0.0, cv2.THRESH_TOZERO, dst=excess)
    out = np.zeros((h, w), bool)
    positive = excess > 0
    if not positive.any():
        return out  # exact: see module docstring
    c4 = min(1.0, min_c)
    bound = nu * (4.0 * c4 + 4.0 * diagonal_c)
    if seed_window > 1 and bound > 0:
        local = cv2.boxFilter(excess, -1, (seed_window, seed_window), normalize=False, borderType=cv2.BORDER_CONSTANT)
        seed = local >= np.float32(bound)
        # a region touching the image edge cuts fewer edges (a corner pixel: two 4-edges and
        # one diagonal), so near the edge the bound is lowered to that
        b = seed_window
        corner = np.float32(nu * (2.0 * c4 + diagonal_c))
        for sl in ((slice(0, b), slice(None)), (slice(h - b, h), slice(None)), (slice(None), slice(0, b)), (slice(None), slice(w - b, w))):
            seed[sl] |= local[sl] >= corner
        seed &= positive
        seed = seed.view(np.uint8)
    else:
        seed = positive.view(np.uint8)
    # the seeds' bounding box (OpenCV's, of the nonzero pixels: no reductions along both axes)
    sx, sy, sw, sh = cv2.boundingRect(seed)
    if sw == 0:
        return out
    margin = max(1, int(roi_margin))
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * margin + 1, 2 * margin + 1))
    # dilate and label only inside the seeds' bounding box plus the margin (same result as
    # on the full frame: no seed lies outside it)
    by0, by1 = max(0, sy - margin - 1), min(h, sy + sh + margin + 1)
    bx0, bx1 = max(0, sx - margin - 1), min(w, sx + sw + margin + 1)
    roi = cv2.dilate(seed[by0:by1, bx0:bx1], k)
    n, box_labels, boxes = _components(roi)
    labels = None  # the labels over the whole frame, made only if a region grows
    for lab in range(1, n):
        x, y, bw, bh = boxes[lab]
        x, y = x + bx0, y + by0
        region = None  # (y0, y1, x0, x1, inside) of the current try
        grow = margin
        for attempt in range(_MAX_GROW + 1):
            if region is None:
                # the component's box plus one pixel of fixed background around it
                y0, y1 = max(0, y - 1), min(h, y + bh + 1)
                x0, x1 = max(0, x - 1), min(w, x + bw + 1)
                # (inside the labelled box: a component lies `margin` px within it, and the
                # box has one pixel more)
                inside = box_labels[y0 - by0 : y1 - by0, x0 - bx0 : x1 - bx0] == lab
            else:
                # grow this component's region by `grow` pixels; if it meets another
                # component the regions are no longer independent: cut everything at once
                py0, py1, px0, px1, pin = region
                y0, y1 = max(0, py0 - grow), min(h, py1 + grow)
                x0, x1 = max(0, px0 - grow), min(w, px1 + grow)
                big = np.zeros((y1 - y0, x1 - x0), np.uint8)
                big[py0 - y0 : py1 - y0, px0 - x0 : px1 - x0] = pin
                kg = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * grow + 1, 2 * grow + 1))
                inside = cv2.dilate(big, kg).view(bool)
                if labels is None:
                    labels = np.zeros((h, w), np.int32)
                    labels[by0:by1, bx0:bx1] = box_labels
                others = labels[y0:y1, x0:x1]
                if np.any(inside & (others != 0) & (others != lab)):
                    return full()
            cr, cd = weights(y0, y1, x0, x1)
            if _surely_empty(excess[y0:y1, x0:x1], inside, cr, cd, nu=nu, diagonal_c=diagonal_c,
                             at_edge=y0 == 0 or x0 == 0 or y1 == h or x1 == w):
                break
            # the pixels next to the fixed region (for the terminals, and: does the foreground
            # touch it? then the constraint may be active)
            near_fixed = _near(~inside)
            fg = _cut_region(window_delta(y0, y1, x0, x1), inside, cr, cd, delta_fg=delta_fg, nu=nu,
                             diagonal_c=diagonal_c, near_fixed=near_fixed)
            if not np.any(fg & near_fixed):
                out[y0:y1, x0:x1] |= fg
                break
            region = (y0, y1, x0, x1, inside.view(np.uint8))
            grow *= 2
        else:
            return full()
    return out
