"""scipy.ndimage, OpenCV and kornia side by side on the image operations the project does.

    python benchmarks/bench_image_ops.py [--repeats 7] [--sizes 384x512,1080x1920]

For each size (the synthetic scenes' 384 x 512 and a phone photo's 1080 x 1920): a person
mask covering about 15 % of the image, with a few specks such as a parser leaves, and a label
map of 20 labels. Each figure is the median wall time of --repeats calls, with OpenCV and
torch on one thread and on their default threads (scipy.ndimage runs on one thread either
way; kornia, much slower, is timed on 384 x 512 only, with fewer calls). "max |diff|" is
against the scipy result (pixels for distances; "exact" means equal arrays).
"""

from __future__ import annotations

import argparse
import io
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from smplicit.geometry import image_ops
from stages.cloth_segmentation import to_frame


def cpu_header() -> str:
    """The CPU model, cores and the SIMD flags that matter for these kernels."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "CPU: lscpu not available"
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    flags = set(fields.get("Flags", "").split())
    simd = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "amx_tile")
            if f in flags]
    return (f"CPU: {fields.get('Model name', '?').strip()}, {fields.get('CPU(s)', '?').strip()} "
            f"logical CPUs; SIMD: {' '.join(simd)}\n"
            f"opencv {cv2.__version__} (default threads {cv2.getNumThreads()}), "
            f"torch {torch.__version__} (default threads {torch.get_num_threads()}), "
            f"scipy {__import__('scipy').__version__}, pillow {Image.__version__}, "
            f"kornia {_kornia_version()}")


def _kornia_version() -> str:
    try:
        import kornia
    except ImportError:
        return "not installed"
    return kornia.__version__


def person_mask(height: int, width: int, seed: int = 0) -> np.ndarray:
    """(H, W) bool: head, torso, arms and legs as ellipses (about 15 % of the image) and a few
    specks of 1-20 pixels around it."""
    yy, xx = np.mgrid[:height, :width].astype(np.float32)
    s, cx = height / 384, width / 2
    wide = (width / height) / (512 / 384)  # wider frames: a wider person, the same share
    mask = np.zeros((height, width), bool)
    parts = [(60, 0, 30, 26), (155, 0, 75, 58), (280, -26, 95, 20), (280, 26, 95, 20),
             (155, -72, 65, 15), (155, 72, 65, 15)]  # (centre y, x offset, radius y, x) at 384
    for ey, ex, ry, rx in parts:
        mask |= (((yy - ey * s) / (ry * s)) ** 2
                 + ((xx - cx - ex * s * wide) / (rx * s * wide)) ** 2 <= 1)
    rng = np.random.default_rng(seed)
    for _ in range(30):
        i, j = rng.integers(0, height - 5), rng.integers(0, width - 5)
        mask[i:i + rng.integers(1, 5), j:j + rng.integers(1, 5)] = True
    return mask


def label_map(mask: np.ndarray, labels: int = 20, seed: int = 0) -> np.ndarray:
    """(H, W) uint8: 0 outside ``mask``; inside, ``labels - 1`` labels as Voronoi cells of
    random sites, like a parser's garments and body parts."""
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(mask)
    pick = rng.choice(len(ys), size=labels - 1, replace=False)
    sites = np.zeros(mask.shape, np.int32)
    sites[ys[pick], xs[pick]] = np.arange(1, labels)
    _, (iy, ix) = ndimage.distance_transform_edt(sites == 0, return_indices=True)
    return np.where(mask, sites[iy, ix], 0).astype(np.uint8)


def photo(height: int, width: int, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8: smooth colour gradients with noise, so that JPEG has detail to code."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:height, :width] / max(height, width)
    base = np.stack([np.sin(9 * xx + 3 * yy), np.cos(7 * yy - 2 * xx), np.sin(5 * (xx + yy))], -1)
    return np.clip(127 + 90 * base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: first-call allocations and lazy imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def set_threads(n: int | None, defaults: tuple[int, int]) -> None:
    """OpenCV and torch on ``n`` threads, or their defaults for None."""
    cv2.setNumThreads(defaults[0] if n is None else n)
    torch.set_num_threads(defaults[1] if n is None else n)


class Table:
    """Rows of (operation, size, tool, ms one thread, ms default threads, result check)."""

    def __init__(self):
        self.rows: list[tuple[str, ...]] = []

    def add(self, op, size, tool, ms1, msd, check):
        fmt = lambda ms: "-" if ms is None else f"{ms:.2f}"
        self.rows.append((op, size, tool, fmt(ms1), fmt(msd), check))

    def print(self):
        head = ("operation", "size", "tool", "ms 1 thread", "ms default", "result vs scipy")
        widths = [max(len(r[k]) for r in [head, *self.rows]) for k in range(6)]
        for row in [head, tuple("-" * w for w in widths), *self.rows]:
            print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())


def timed(fn, repeats: int, defaults: tuple[int, int]) -> tuple[float, float]:
    """Median ms of ``fn`` on one thread and on the default threads."""
    out = []
    for n in (1, None):
        set_threads(n, defaults)
        out.append(median_ms(fn, repeats))
    set_threads(None, defaults)
    return out[0], out[1]


def diff(a: np.ndarray, b: np.ndarray) -> str:
    if a.shape != b.shape:
        return f"shape {b.shape} != {a.shape}"
    if np.array_equal(a, b):
        return "exact"
    d = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return f"max |diff| {d.max():.2e}, {100 * (d > 0).mean():.1f} % differ"


def bench_distance(table, size, mask, repeats, defaults, with_kornia):
    """Euclidean distance of every background pixel to the person (silhouette fit's map)."""
    bg = ~mask
    ref = ndimage.distance_transform_edt(bg)
    u8 = bg.view(np.uint8)
    raw = lambda: cv2.distanceTransform(u8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    checks = []
    for n in (1, None):  # OpenCV's float32 result differs in its last bit with the threads
        set_threads(n, defaults)
        checks.append(diff(ref.astype(np.float32), raw()))
    table.add("EDT", size, "scipy distance_transform_edt (float64)",
              *timed(lambda: ndimage.distance_transform_edt(bg), repeats, defaults), "-")
    table.add("EDT", size, "cv2.distanceTransform PRECISE (float32)",
              *timed(raw, repeats, defaults),
              f"vs scipy as float32: 1 thread {checks[0]}; default {checks[1]}")
    table.add("EDT", size, "image_ops.distance_to_zero (cv2, exact)",
              *timed(lambda: image_ops.distance_to_zero(bg), repeats, defaults),
              diff(ref, image_ops.distance_to_zero(bg)))
    if with_kornia:
        from kornia.contrib import distance_transform

        image = torch.from_numpy(mask.astype(np.float32))[None, None]  # kornia: to nonzero
        approx = distance_transform(image)[0, 0].numpy()
        table.add("EDT", size, "kornia.contrib.distance_transform",
                  *timed(lambda: distance_transform(image), max(repeats // 3, 1), defaults),
                  diff(ref, approx))
    ind = lambda: ndimage.distance_transform_edt(bg, return_indices=True)
    table.add("EDT + nearest index", size, "scipy return_indices",
              *timed(ind, repeats, defaults), "-")
    lab = lambda: cv2.distanceTransformWithLabels(
        u8, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
    dist5 = lab()[0]
    table.add("EDT + nearest index", size, "cv2 WithLabels (mask 5: approximate)",
              *timed(lab, repeats, defaults), diff(ref, dist5) + " (distances)")


def bench_morphology(table, size, mask, repeats, defaults, with_kornia):
    """Dilation and erosion of the person mask: 3 x 3 square, disk of radius 3 (as
    ``synth/corrupt.py``), the default cross 3 times (``binary_dilation(iterations=3)``)."""
    yy, xx = np.mgrid[-3:4, -3:4]
    disk = xx ** 2 + yy ** 2 <= 9
    square = np.ones((3, 3), bool)
    cross = ndimage.generate_binary_structure(2, 1)
    u8 = mask.view(np.uint8)
    cases = [("dilate 3x3", square, 1, True), ("dilate disk r3", disk, 1, True),
             ("dilate cross x3", cross, 3, True), ("erode 3x3", square, 1, False),
             ("erode disk r3", disk, 1, False)]
    for name, se, it, grow in cases:
        op = ndimage.binary_dilation if grow else ndimage.binary_erosion
        ref = op(mask, se, iterations=it)
        table.add(name, size, "scipy binary_dilation/erosion",
                  *timed(lambda op=op, se=se, it=it: op(mask, se, iterations=it), repeats,
                         defaults), "-")
        kernel = se.astype(np.uint8)
        if grow:
            fn = lambda k=kernel, it=it: cv2.dilate(u8, k, iterations=it)
        else:  # scipy erodes from outside the image (border_value 0)
            fn = lambda k=kernel, it=it: cv2.erode(
                u8, k, iterations=it, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        table.add(name, size, "cv2.dilate/erode", *timed(fn, repeats, defaults),
                  diff(ref, fn().view(bool)))
        if with_kornia and it == 1:
            import kornia.morphology as km

            image = torch.from_numpy(mask.astype(np.float32))[None, None]
            kop = km.dilation if grow else km.erosion
            k = torch.from_numpy(se.astype(np.float32))
            fn = lambda kop=kop, k=k, image=image: kop(image, k)
            table.add(name, size, "kornia.morphology",
                      *timed(fn, max(repeats // 3, 1), defaults), diff(ref, fn()[0, 0] > 0.5))


def bench_components(table, size, mask, repeats, defaults, with_kornia):
    """8-connected regions of the mask with their sizes (``remove_small_regions``)."""
    eight = np.ones((3, 3), bool)

    def scipy_cc():
        regions, _ = ndimage.label(mask, structure=eight)
        return regions, np.bincount(regions.ravel())

    regions, sizes = scipy_cc()
    table.add("label 8-conn + sizes", size, "scipy label + bincount",
              *timed(scipy_cc, repeats, defaults), f"{len(sizes) - 1} regions")
    fn = lambda: cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8,
                                                  ltype=cv2.CV_32S)
    _, labels, stats, _ = fn()
    same = diff(regions, labels)
    same += ", sizes " + diff(sizes, stats[:, cv2.CC_STAT_AREA])
    table.add("label 8-conn + sizes", size, "cv2.connectedComponentsWithStats",
              *timed(fn, repeats, defaults), same)
    if with_kornia:
        from kornia.contrib import connected_components

        image = torch.from_numpy(mask.astype(np.float32))[None, None]
        out = connected_components(image, num_iterations=100)[0, 0].numpy()
        got = len(np.unique(out[mask]))
        table.add("label 8-conn + sizes", size, "kornia connected_components (100 it.)",
                  *timed(lambda: connected_components(image, num_iterations=100), 1,
                         defaults), f"{got} regions (labels only, no sizes)")


def bench_decode(table, size, labels, repeats, defaults):
    """PNG label maps (greyscale and palette) and a JPEG photo; nearest-pixel resize of the
    label map to the working frame (longer side 1280, ``cloth_segmentation.max_side``)."""
    h, w = labels.shape
    buf = io.BytesIO()
    Image.fromarray(labels).save(buf, format="PNG")
    grey = np.frombuffer(buf.getvalue(), np.uint8)
    pal = Image.fromarray(labels, mode="L").convert("P")
    pal.putpalette(np.arange(768, dtype=np.uint8).tolist())
    buf = io.BytesIO()
    pal.save(buf, format="PNG")
    palette_png = np.frombuffer(buf.getvalue(), np.uint8)
    pil = lambda data: np.array(Image.open(io.BytesIO(data.tobytes())))
    cvd = lambda data: cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    table.add("decode PNG labels (L)", size, "PIL", *timed(lambda: pil(grey), repeats, defaults),
              "-")
    table.add("decode PNG labels (L)", size, "cv2.imdecode UNCHANGED",
              *timed(lambda: cvd(grey), repeats, defaults), diff(pil(grey), cvd(grey)))
    table.add("decode PNG labels (P)", size, "PIL (palette indices)",
              *timed(lambda: pil(palette_png), repeats, defaults), "-")
    got = cvd(palette_png)
    table.add("decode PNG labels (P)", size, "cv2.imdecode UNCHANGED",
              *timed(lambda: cvd(palette_png), repeats, defaults),
              f"{got.dtype} {got.shape}: colours, the indices are lost")
    rgb = photo(h, w)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=90)
    jpeg = np.frombuffer(buf.getvalue(), np.uint8)
    pil_rgb = lambda: np.array(Image.open(io.BytesIO(jpeg.tobytes())).convert("RGB"))
    cv_rgb = lambda: cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    table.add("decode JPEG photo", size, "PIL .convert('RGB')", *timed(pil_rgb, repeats, defaults),
              "-")
    table.add("decode JPEG photo", size, "cv2.imdecode + BGR->RGB",
              *timed(cv_rgb, repeats, defaults), diff(pil_rgb(), cv_rgb()))
    scale = min(1.0, 1280 / max(w, h))
    frame = (round(w * scale), round(h * scale))
    if frame == (w, h):
        return
    ref = to_frame(labels, "labels", (w, h), frame)
    fsize = f"{size} -> {frame[1]}x{frame[0]}"
    table.add("resize labels nearest", fsize, "numpy (cloth_segmentation.to_frame)",
              *timed(lambda: to_frame(labels, "labels", (w, h), frame), repeats, defaults), "-")
    for name, flag in (("cv2.resize NEAREST_EXACT", cv2.INTER_NEAREST_EXACT),
                       ("cv2.resize NEAREST", cv2.INTER_NEAREST)):
        fn = lambda flag=flag: cv2.resize(labels, frame, interpolation=flag)
        table.add("resize labels nearest", fsize, name, *timed(fn, repeats, defaults),
                  diff(ref, fn()))
    fn = lambda: np.asarray(Image.fromarray(labels).resize(frame, Image.Resampling.NEAREST))
    table.add("resize labels nearest", fsize, "PIL NEAREST", *timed(fn, repeats, defaults),
              diff(ref, fn()))


def bench_differentiable(table, size, mask, repeats, defaults):
    """What the silhouette fit does with its distance map: it is computed once from the
    target mask (data, no gradient) and sampled with grid_sample at the projected vertices
    every iteration; the gradient flows through the sample positions only."""
    import torch.nn.functional as F

    outside = torch.from_numpy(image_ops.distance_to_zero(~mask).astype(np.float32))
    h, w = mask.shape
    uv = (torch.rand(10475, 2, generator=torch.Generator().manual_seed(0))
          * torch.tensor([w, h])).requires_grad_(True)  # an SMPL-X body's vertices

    def sample_and_backward():
        grid = torch.stack([uv[:, 0] / w * 2 - 1, uv[:, 1] / h * 2 - 1], -1)[None, None]
        F.grid_sample(outside[None, None], grid, align_corners=False,
                      padding_mode="border").mean().backward()

    table.add("fit: sample map + backward", size, "grid_sample, 10475 points",
              *timed(sample_and_backward, repeats, defaults), "per Adam iteration")
    psi = ndimage.distance_transform_edt(~mask)
    table.add("gaussian blur sigma 0.7", size, "scipy gaussian_filter",
              *timed(lambda: ndimage.gaussian_filter(psi, 0.7), repeats, defaults), "-")
    try:
        from kornia.filters import gaussian_blur2d
    except ImportError:
        return
    image = torch.from_numpy(psi)[None, None]
    fn = lambda: gaussian_blur2d(image, (7, 7), (0.7, 0.7), border_type="reflect")
    table.add("gaussian blur sigma 0.7", size, "kornia gaussian_blur2d (float64)",
              *timed(fn, repeats, defaults),
              diff(ndimage.gaussian_filter(psi, 0.7), fn()[0, 0].numpy()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sizes", default="384x512,1080x1920", help="HxW,HxW")
    args = parser.parse_args()
    print(cpu_header())
    defaults = (cv2.getNumThreads(), torch.get_num_threads())
    table = Table()
    for k, text in enumerate(args.sizes.split(",")):
        h, w = (int(v) for v in text.split("x"))
        mask = person_mask(h, w)
        labels = label_map(mask)
        size = f"{h}x{w}"
        print(f"{size}: person {100 * mask.mean():.1f} % of the image, "
              f"{len(np.unique(labels))} label values", flush=True)
        with_kornia = k == 0
        bench_distance(table, size, mask, args.repeats, defaults, with_kornia)
        bench_morphology(table, size, mask, args.repeats, defaults, with_kornia)
        bench_components(table, size, mask, args.repeats, defaults, with_kornia)
        bench_decode(table, size, labels, args.repeats, defaults)
        if with_kornia:
            bench_differentiable(table, size, mask, args.repeats, defaults)
    table.print()


if __name__ == "__main__":
    main()
