"""Step 2 of :func:`benchmark.detect.detect`: lit pixels → connected components → blobs.

**Components** (OpenCV, 8-connected); specks below ``min_area`` take no part, and a blob must
reach ``peak_min`` somewhere (noise that just crosses the threshold does not), though faint pieces
next to a bright one survive.  **Stripe merging**: a rolling shutter cuts a modulated LED into
bands, so pieces whose extents overlap across the stripes and whose gap along them is shorter
than the disk itself (and than the longest dark stripe the LED map's lowest frequency can make)
are merged, greedily, closest first, as long as the union stays disk-sized, or, given the image,
up to ``MERGE_LONG_RATIO`` times as long as wide where the two face each other with chords of one
outline (an elongated bulb, seen obliquely) or one is a dim band of the other's glow
(:func:`_faces_chords`).  Fixtures that are not disks (``shape_model == 'any'``: panels, linear
fixtures) have no disk-sized union: their pieces merge by pixel distance instead, within one dark
stripe (:func:`_merge_near`).

**Regions of interest** (a big mono raw frame): the lit and bright pixels are reduced to 8 × 8
blocks (one compare and a 64-bit "any" per block), the block components that could interact in
merging (within keeping or merging reach, with room to spare) are grouped, and :func:`segment`
runs inside each group's region, on that group's pixels only (:func:`find_blobs`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from benchmark.detect.background import Frame
from benchmark.detect.params import DEFAULT_PARAMS, DetectParams


@dataclass
class Blob:
    x0: int
    y0: int
    mask: np.ndarray           # (h, w) bool: lit pixels of the merged blob (bbox-local)
    pieces: int


# ----------------------------------------------------------------------------- components
def segment(img: np.ndarray, threshold: float, aspect: float = 1.0,
            max_gap_lines: float | None = None, peak_min: float | None = None,
            allowed: np.ndarray | None = None, params: DetectParams = DEFAULT_PARAMS) -> list[Blob]:
    """Lit pixels → connected components → merged blobs (bbox-local masks); a blob whose brightest
    pixel stays below ``peak_min`` is noise that crossed the threshold, and is dropped.
    ``allowed`` (bool, img's shape): only these pixels may be lit (a region of interest)."""
    mask = img > threshold
    if allowed is not None:
        mask &= allowed
    mask = mask.view(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return []
    stats = stats[1:]
    comp = np.arange(1, n)
    big = stats[:, 4] >= params.min_area          # specks of noise take no part (and cannot snowball)
    if peak_min is not None and big.any():
        big = _bright_or_near(img, labels, stats, comp, big, peak_min, aspect)
    stats, comp = stats[big], comp[big]
    if not len(stats):
        return []
    if len(stats) > params.max_components:
        keep = np.argsort(-stats[:, 4])[:params.max_components]
        stats, comp = stats[keep], comp[keep]
    if params.shape_model == "any":
        groups = _merge_near(labels, stats, comp, max_gap_lines)
    else:
        groups = _merge_pieces(stats, aspect, max_gap_lines, img, threshold)
    blobs = []
    for g in groups:
        st = stats[g]
        area = int(st[:, 4].sum())
        if area < params.min_area:
            continue
        x0, y0 = int(st[:, 0].min()), int(st[:, 1].min())
        x1 = int((st[:, 0] + st[:, 2]).max())
        y1 = int((st[:, 1] + st[:, 3]).max())
        sub = labels[y0:y1, x0:x1]
        m = np.isin(sub, comp[g])
        if peak_min is not None and float(img[y0:y1, x0:x1][m].max()) < peak_min:
            continue
        blobs.append(Blob(x0, y0, m, len(g)))
    return blobs


def _bright_or_near(img: np.ndarray, labels: np.ndarray, stats: np.ndarray, comp: np.ndarray,
                    big: np.ndarray, peak_min: float, aspect: float) -> np.ndarray:
    """Which of the ``big`` components to keep: those whose brightest pixel reaches ``peak_min``,
    and faint ones next to one of those (a dim stripe band, a cap of its disk)."""
    bi_ = np.nonzero(big)[0]
    peaks = np.empty(len(bi_))
    for j, k in enumerate(bi_):
        x, y, w, h = stats[k, :4]
        peaks[j] = img[y:y + h, x:x + w][labels[y:y + h, x:x + w] == comp[k]].max()
    keep = np.zeros(len(comp), bool)
    keep[np.nonzero(big)[0][peaks >= peak_min]] = True
    fi, bi = np.nonzero(big & ~keep)[0], np.nonzero(keep)[0]
    if len(fi) and len(bi):
        f, b = stats[fi].astype(float), stats[bi].astype(float)
        gx = np.maximum(0, np.maximum(f[:, None, 0] - (b[None, :, 0] + b[None, :, 2]),
                                      b[None, :, 0] - (f[:, None, 0] + f[:, None, 2])))
        gy = np.maximum(0, np.maximum(f[:, None, 1] - (b[None, :, 1] + b[None, :, 3]),
                                      b[None, :, 1] - (f[:, None, 1] + f[:, None, 3])))
        reach = np.maximum(b[None, :, 2], b[None, :, 3]) * max(aspect, 1 / aspect) + 2
        near = ((gx <= reach) & (gy <= reach)).any(axis=1)
        keep[fi[near]] = True
    return keep


MERGE_DISK_RATIO = 1.3       # a union this many times as long as wide (across the stripes) is a disk
MERGE_LONG_RATIO = 4.0       # ... up to this, an elongated bulb if the pieces face with chords
MERGE_GLOW_PEAK = 0.5        # ... or one peaks at most this fraction of the other (its glow)
MERGE_CHORD_LEVEL = 0.5      # a line's chord: its pixels at this fraction of its brightest
MERGE_FACE_LINES = 3
MERGE_FACE_AGREE = 0.5       # ... their facing lines' widths agree to this ratio
MERGE_FACE_WIDE = 0.6        # ... and one of them is this much of its piece's widest line


def _merge_pieces(stats: np.ndarray, aspect: float, max_gap_lines: float | None,
                  img: np.ndarray | None = None, threshold: float = 0.0) -> list[list[int]]:
    """Greedy merge of component bboxes (x, y, w, h) split by stripes (see the module docstring):
    the mergeable pair with the smallest gap first (the first such pair in index order on a tie),
    until no pair is mergeable.  Only the merged piece's gaps change at each step, so the pair
    matrix is kept, with each row's smallest gap, and updated by one row and column.  With
    ``img`` (the components' image, lit above ``threshold``) a union longer than a disk may merge
    too, where :func:`_elongated_ok` says so; a pair refused stays refused until one of it grows."""
    n = len(stats)
    groups = [[i] for i in range(n)]
    box = stats[:, :4].astype(float).copy()          # x, y, w, h
    area = stats[:, 4].astype(float).copy()
    lim = np.inf if max_gap_lines is None else max_gap_lines + 1
    ratio = MERGE_DISK_RATIO if img is None else MERGE_LONG_RATIO
    every = np.arange(n)
    G = _gaps(box, area, every[:, None], every[None, :], aspect, lim, ratio)
    G[every, every] = np.inf
    rowarg = np.argmin(G, axis=1) if n else every
    rowmin = G[every, rowarg]
    alive = np.ones(n, bool)
    while n >= 2:
        i = int(np.argmin(rowmin))
        if not np.isfinite(rowmin[i]):
            break
        a, c = i, int(rowarg[i])                     # a < c: the first of a symmetric pair
        if img is not None and not _elongated_ok(img, threshold, box, area, a, c, aspect, lim):
            G[a, c] = G[c, a] = np.inf
            for r in (a, c):
                rowarg[r] = int(np.argmin(G[r]))
                rowmin[r] = G[r, rowarg[r]]
            continue
        nx0, ny0 = min(box[a, 0], box[c, 0]), min(box[a, 1], box[c, 1])
        nx1 = max(box[a, 0] + box[a, 2], box[c, 0] + box[c, 2])
        ny1 = max(box[a, 1] + box[a, 3], box[c, 1] + box[c, 3])
        box[a] = (nx0, ny0, nx1 - nx0, ny1 - ny0)
        area[a] += area[c]
        groups[a] += groups[c]
        groups[c] = []
        G[c, :] = G[:, c] = np.inf
        alive[c] = False
        row = np.where(alive, _gaps(box, area, a, every, aspect, lim, ratio), np.inf)
        row[a] = np.inf
        G[a, :] = G[:, a] = row
        # rows whose smallest gap was to a or c look again; the others compare their gap to a
        stale = (rowarg == a) | (rowarg == c)
        better = ~stale & ((row < rowmin) | ((row == rowmin) & (a < rowarg)))
        rowmin[better], rowarg[better] = row[better], a
        stale[a] = True
        st = np.nonzero(stale)[0]
        rowarg[st] = np.argmin(G[st], axis=1)
        rowmin[st] = G[st, rowarg[st]]
        rowmin[c] = np.inf
    return [g for g in groups if g]


def _merge_near(labels: np.ndarray, stats: np.ndarray, comp: np.ndarray,
                max_gap_lines: float | None) -> list[list[int]]:
    """Stripe merging for fixtures that are not disks (``shape_model == 'any'``): a panel's yawed
    outline, whose pieces' boxes reach into the next panel's, and a linear fixture, cut along its
    length into many bands (askew, into bands that share no line along the stripes), have no
    disk-sized union.  Pieces merge, transitively, where a pixel of one lies within
    ``max_gap_lines`` + 1 (the longest dark stripe) and 1.2 times its larger side + 2 px (half
    that side + 2 px where the map gives no frequency, hence no longest stripe) of a
    pixel of the other (Chebyshev distance, as the bands of a fixture askew face each other
    across a corner): the pieces of one fixture are never farther apart than a dark stripe,
    separate fixtures are (a 1.2 m grid of panels leaves ~0.6 m between them)."""
    n = len(stats)
    parent = np.arange(n)

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    index = np.full(int(labels.max()) + 1, -1)
    index[comp] = np.arange(n)
    lim = np.inf if max_gap_lines is None else max_gap_lines + 1
    # without a frequency (OOK, or none) the longest dark stripe is unknown: half the piece's
    # larger side bridges a panel's own stripes but not the gap to its neighbour in a grid
    side = 0.5 if max_gap_lines is None else 1.2
    H, W = labels.shape
    for k in range(n):
        x, y, w, h = (int(q) for q in stats[k, :4])
        r = int(min(lim, side * max(w, h) + 2))
        x0, y0, x1, y1 = max(x - r, 0), max(y - r, 0), min(x + w + r, W), min(y + h + r, H)
        sub = labels[y0:y1, x0:x1]
        near = cv2.dilate((sub == comp[k]).view(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        for j in index[np.unique(sub[near > 0])]:
            if j >= 0:
                parent[root(j)] = root(k)
    groups: dict[int, list[int]] = {}
    for k in range(n):
        groups.setdefault(root(k), []).append(k)
    return list(groups.values())


def _gaps(box: np.ndarray, area: np.ndarray, ia: np.ndarray, ib: np.ndarray, aspect: float,
          lim: float, ratio: float = MERGE_DISK_RATIO) -> np.ndarray:
    """The gap (lines) between pieces ``ia`` and ``ib`` (index arrays that broadcast) where they
    may merge, inf where they may not: stacked across the stripes (sharing columns for stripes
    across rows, rows for stripes across columns), closer than the disk is wide, their union
    at most ``ratio`` times as long as wide (disk-sized) and fairly filled."""
    return np.minimum(*_stacked_gaps(box, area, ia, ib, aspect, lim, ratio))


def _stacked_gaps(box, area, ia, ib, aspect: float, lim: float, ratio: float):
    """:func:`_gaps` for pieces stacked vertically (stripes across rows) and horizontally."""
    x0a, y0a, wa, ha = (box[ia, k] for k in range(4))
    x0b, y0b, wb, hb = (box[ib, k] for k in range(4))
    x1a, y1a, x1b, y1b = x0a + wa, y0a + ha, x0b + wb, y0b + hb
    ov_x = np.minimum(x1a, x1b) - np.maximum(x0a, x0b)
    ov_y = np.minimum(y1a, y1b) - np.maximum(y0a, y0b)
    gap_y, gap_x = -ov_y, -ov_x
    mw, mh = np.minimum(wa, wb), np.minimum(ha, hb)
    Wmax, Hmax = np.maximum(wa, wb), np.maximum(ha, hb)
    ux = np.maximum(x1a, x1b) - np.minimum(x0a, x0b)
    uy = np.maximum(y1a, y1b) - np.minimum(y0a, y0b)
    # stripes across rows: pieces stacked vertically, sharing columns
    rows = ((ov_x >= 0.5 * mw) & (gap_y <= np.minimum(1.2 * aspect * Wmax + 2, lim))
            & (uy <= ratio * aspect * Wmax + 3))
    cols = ((ov_y >= 0.5 * mh) & (gap_x <= np.minimum(1.2 / aspect * Hmax + 2, lim))
            & (ux <= ratio / aspect * Hmax + 3))
    # the lit pieces of a striped disk fill a fair part of their union's box
    fill = (area[ia] + area[ib]) / np.maximum(ux * uy, 1.0) >= 0.1
    return np.where(rows & fill, gap_y, np.inf), np.where(cols & fill, gap_x, np.inf)


# ------------------------------------------------------------------ elongated bulbs, glow bands
def _elongated_ok(img, threshold: float, box, area, a: int, c: int, aspect: float, lim: float) -> bool:
    """Whether pieces ``a`` and ``c`` may merge: their union disk-sized, or, longer, the two facing
    each other across the stripes with chords of one outline (:func:`_faces_chords`)."""
    if np.isfinite(_gaps(box, area, a, c, aspect, lim, MERGE_DISK_RATIO)):
        return True
    rows, _ = _stacked_gaps(box, area, a, c, aspect, lim, MERGE_LONG_RATIO)
    axis = 0 if np.isfinite(rows) else 1
    first, second = (a, c) if box[a, 1 - axis] <= box[c, 1 - axis] else (c, a)
    return _faces_chords(img, box[first], box[second], axis, threshold)


def _chords(img: np.ndarray, lines: np.ndarray, lo: int, hi: int, axis: int, lit: float) -> np.ndarray:
    """Each line's chord (px) across [lo, hi): its pixels at ``MERGE_CHORD_LEVEL`` of the line's
    brightest or more (the line's own level: the stripes' modulation divides out, and so does a
    band's dim first and last lines), 0 for a line whose brightest stays under ``lit``."""
    out = np.zeros(len(lines))
    inside = (lines >= 0) & (lines < img.shape[axis])
    if hi <= lo or not inside.any():
        return out
    ln = lines[inside]
    sub = img[ln, lo:hi] if axis == 0 else img[lo:hi, ln].T
    top = sub.max(axis=1)
    on = sub >= MERGE_CHORD_LEVEL * top[:, None]
    first, last = on.argmax(axis=1), on.shape[1] - 1 - on[:, ::-1].argmax(axis=1)
    out[inside] = np.where(top >= lit, last - first + 1, 0)
    return out


def _faces_chords(img: np.ndarray, box_a, box_c, axis: int, lit: float) -> bool:
    """Whether two pieces stacked across the stripes (a before c along the stripe axis) face
    each other with chords of one outline.  Facing chords: the widest on the
    ``MERGE_FACE_LINES`` lines each nearest the gap; one of them must be ``MERGE_FACE_WIDE`` of
    its piece's widest (two bulbs face each other with the tips of both their caps), and they
    must agree to ``MERGE_FACE_AGREE`` unless the narrower is a cap's widest (the outline narrows
    on across the gap).  Or one is at most ``MERGE_GLOW_PEAK`` as bright as the other: a band of
    its glow (striped like the bulb, its bright bands separate beyond the disk)."""
    s0, sl, c0, cl = (1, 3, 0, 2) if axis == 0 else (0, 2, 1, 3)
    lo = int(min(box_a[c0], box_c[c0]))
    hi = int(max(box_a[c0] + box_a[cl], box_c[c0] + box_c[cl]))
    wa = _chords(img, np.arange(int(box_a[s0]), int(box_a[s0] + box_a[sl])), lo, hi, axis, lit)
    wc = _chords(img, np.arange(int(box_c[s0]), int(box_c[s0] + box_c[sl])), lo, hi, axis, lit)
    if not (wa.max() > 0 and wc.max() > 0):
        return False
    pa, pc = (float(img[int(b[1]):int(b[1] + b[3]), int(b[0]):int(b[0] + b[2])].max()) for b in (box_a, box_c))
    if min(pa, pc) <= MERGE_GLOW_PEAK * max(pa, pc):
        return True        # a band of the other's glow (or a dim cap) beyond a dark stripe
    fa, fc = wa[-MERGE_FACE_LINES:].max(), wc[:MERGE_FACE_LINES].max()
    wide_a, wide_c = fa >= MERGE_FACE_WIDE * wa.max(), fc >= MERGE_FACE_WIDE * wc.max()
    if not (wide_a or wide_c):
        return False                               # two caps' tips
    if min(fa, fc) >= MERGE_FACE_AGREE * max(fa, fc):
        return True
    # the narrower side a cap cut off by the last dark stripe (its facing line its widest: the
    # outline narrows on across the gap, towards the tip)
    return wide_a if fa < fc else wide_c


# --------------------------------------------------------------------- regions of interest
def _block_any(mask: np.ndarray, f: int) -> np.ndarray:
    """(ceil(H/f), ceil(W/f)) bool: whether any pixel of each f×f block of a uint8 mask is set."""
    H, W = mask.shape
    if f == 8 and H % 8 == 0 and W % 8 == 0 and mask.flags.c_contiguous:
        # eight bytes of a row at a time as one 64-bit word, then eight rows
        packed = mask.view(np.uint64).reshape(H // 8, 8, W // 8)
        return np.bitwise_or.reduce(packed, axis=1) != 0
    return cv2.dilate(mask, np.ones((f, f), np.uint8), anchor=(0, 0))[::f, ::f] > 0


def _above(src: np.ndarray, t_lit: float, t_bright: float):
    """(compare, lit level, bright level) for ``src``'s own dtype, the levels taken loosely (a
    pixel at the threshold counts: a region may hold more, never less)."""
    if np.issubdtype(src.dtype, np.integer):
        info = np.iinfo(src.dtype)
        tl = int(min(max(math.floor(t_lit) - 1, info.min), info.max))
        tb = int(min(max(math.floor(t_bright) - 1, info.min), info.max))
        cvt = src.dtype in (np.uint8, np.uint16, np.int16)

        def above(a, t):
            return cv2.compare(a, t, cv2.CMP_GT) if cvt else (a > t).view(np.uint8)
        return above, tl, tb
    marg = 1e-4 * max(abs(t_lit), abs(t_bright), 1e-30)

    def above(a, t):
        return (a > t).view(np.uint8)
    return above, t_lit - marg, t_bright - marg


def _lit_blocks(src: np.ndarray, t_lit: float, t_bright: float, f: int) -> tuple[np.ndarray, np.ndarray]:
    """(lit, bright) f×f block views of ``src``: whether any pixel of a block is above each level."""
    H = src.shape[0]
    above, tl_, tb_ = _above(src, t_lit, t_bright)
    lit_s = _block_any(above(src, tl_), f)
    # bright pixels only where something is lit: the block rows that hold lit blocks
    bri_s = np.zeros_like(lit_s)
    rows = np.flatnonzero(lit_s.any(axis=1))
    if len(rows):
        cuts = np.flatnonzero(np.diff(rows) > 1)
        for r0, r1 in zip(np.r_[rows[0], rows[cuts + 1]], np.r_[rows[cuts], rows[-1]] + 1):
            bri_s[r0:r1] = _block_any(above(src[r0 * f:min(r1 * f, H)], tb_), f)
    return lit_s, bri_s


def candidate_rois(src: np.ndarray, t_lit: float, t_bright: float, aspect: float,
                   params: DetectParams = DEFAULT_PARAMS
                   ) -> list[tuple[int, int, int, int, np.ndarray]] | None:
    """Regions of interest that hold every blob :func:`segment` can keep, from a block-max view.

    ``src`` is the mono image (its own dtype); a pixel is lit above ``t_lit``, bright above
    ``t_bright`` (both in ``src`` units, taken loosely: a region may hold more, never less).  The
    lit pixels are reduced to f×f blocks (``roi_factor``; any lit pixel lights its block); block
    components that could interact in :func:`segment` (a faint piece within keeping reach of a
    bright one, pieces within merging distance: ≤ 1.3 · max(aspect, 1/aspect) · size + 2 px, plus
    a block) are grouped; groups without a bright block are dropped.  Returns (y0, y1, x0, x1,
    allowed) per group, ``allowed`` the group's own blocks at full resolution (other groups'
    pixels inside the same box are not its business), or None when the frame is too busy for
    this to pay (more than ``max_roi_components`` block components).
    """
    f = params.roi_factor
    lit_s, bri_s = _lit_blocks(src, t_lit, t_bright, f)
    return group_rois(lit_s, bri_s, *src.shape, aspect, params)


def group_rois(lit_s: np.ndarray, bri_s: np.ndarray, H: int, W: int, aspect: float,
               params: DetectParams = DEFAULT_PARAMS
               ) -> list[tuple[int, int, int, int, np.ndarray]] | None:
    """:func:`candidate_rois` from its block views (``roi_factor`` blocks of an H × W image that
    hold a lit pixel, ``lit_s``, or a bright one, ``bri_s``)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    f = params.roi_factor
    n, lab, st, _ = cv2.connectedComponentsWithStats(lit_s.view(np.uint8), connectivity=8)
    if n <= 1:
        return []
    if n - 1 > params.max_roi_components:
        return None
    bright = np.unique(lab[bri_s & (lab > 0)])
    if not len(bright):
        return []
    st = st[1:].astype(np.int64)
    bx0, by0 = st[:, 0] * f, st[:, 1] * f
    bx1, by1 = np.minimum((st[:, 0] + st[:, 2]) * f, W), np.minimum((st[:, 1] + st[:, 3]) * f, H)
    size = np.maximum(bx1 - bx0, by1 - by0)
    r = np.ceil(1.3 * max(aspect, 1.0 / aspect) * size + 3 + f)
    # i's reach box meets j's box (or the other way round)
    gx = np.maximum(bx0[:, None] - bx1[None, :], bx0[None, :] - bx1[:, None])
    gy = np.maximum(by0[:, None] - by1[None, :], by0[None, :] - by1[:, None])
    reach = np.maximum(r[:, None], r[None, :])
    _, grp = connected_components(csr_matrix((gx <= reach) & (gy <= reach)), directed=False)
    rois = []
    for gid in np.unique(grp[bright - 1]):
        members = np.nonzero(grp == gid)[0]
        x0, y0 = int(bx0[members].min()), int(by0[members].min())
        x1, y1 = int(bx1[members].max()), int(by1[members].max())
        sy0, sx0 = y0 // f, x0 // f
        sy1, sx1 = -(-y1 // f), -(-x1 // f)
        own = np.isin(lab[sy0:sy1, sx0:sx1], members + 1)
        allowed = np.repeat(np.repeat(own, f, axis=0), f, axis=1)
        allowed = allowed[y0 - sy0 * f:y1 - sy0 * f, x0 - sx0 * f:x1 - sx0 * f]
        rois.append((y0, y1, x0, x1, allowed))
    rois.sort(key=lambda q: (q[0], q[2]))
    return rois


def find_blobs(fr: Frame, aspect: float, max_gap: float | None, params: DetectParams) -> list[Blob]:
    """The frame's blobs (frame coordinates): in its regions of interest on the regions path,
    where they pay, else over the whole frame."""
    rois = fr.rois
    if fr.regions:
        off = float(fr.black)
        rois = candidate_rois(fr.src, fr.thr + off, fr.peak_min + off, aspect, params)
    if rois is None:
        return segment(fr.whole(), fr.thr, aspect, max_gap, peak_min=fr.peak_min, params=params)
    blobs = []
    for y0, y1, x0, x1, allowed in rois:
        img = fr.photo_maps(y0, y1, x0, x1)[0] if fr.photo else fr.gray(y0, y1, x0, x1)
        for bl in segment(img, fr.thr, aspect, max_gap, peak_min=fr.peak_min, allowed=allowed,
                          params=params):
            bl.x0 += x0
            bl.y0 += y0
            blobs.append(bl)
    return blobs
