"""Image-formation benchmark: skip rules on/off, 1024² vs 64², and a fully heterogeneous 1 Mpx map set.

Usage::

    python benchmarks/imaging_skip.py                # everything, writes imaging_skip.md / .json beside this file
    python benchmarks/imaging_skip.py --only pc het  # a subset of the groups (pc, ratio, het)
    python benchmarks/imaging_skip.py --repeats 5 --threads 1

Each configuration runs in its own Python subprocess, so its peak memory is that process's high-water mark
(``VmHWM`` from ``/proc/self/status``); ``setup MB`` is the mark after imports and scene set-up, before the first
render, and ``peak MB`` the mark after all renders. Times are medians over ``--repeats`` renders after one warm-up
render (a configuration whose warm-up takes longer than ``--slow-s`` is timed once more only). The machine may be
shared: the medians and the spread (min–max) are reported as measured.

Scenes (float32, 31 wavelengths 400–700 nm, VCT-Derma model 2, 10 mm field of view):

- ``pc``: piecewise-constant lesion phantom at 1024²: a hard-edged 2 mm-radius disk lesion 0.1 mm deep, blood
  0.02 / 0.04 in the two image halves, constant epidermal melanin and carotene maps. Every skip rule on, then each
  one off, then all off.
- ``ratio``: the same phantom at 64² and 1024² (all rules on), with and without the lateral spread.
- ``het``: a fully heterogeneous 1 Mpx map set: epidermal melanin, blood, SO2, carotene, lesion mask and lesion
  depth all uniform random per pixel (every pixel different): the spectral solve (``reflectance_image``)
  forward and forward + backward (chunked, gradient checkpointing per chunk), and the whole dermatoscope
  (heterogeneous chromophores + the disk lesion at one depth) forward and forward + backward.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
N_WL = 31


def vmhwm_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


# ---------------------------------------------------------------------------------------------- child side
def _pc_maps(torch, n, pitch):
    from skinoptics.imaging import disk_mask

    mask = disk_mask((n, n), pitch, 2.0, edge_width_px=0.0, dtype=torch.float32)[:, 0]
    blood = torch.full((1, n, n), 0.02)
    blood[..., : n // 2] = 0.04
    return {
        "lesion_mask": mask,
        "blood": blood,
        "epidermal_melanin": torch.full((1, n, n), 0.02),
        "carotene": torch.full((1, n, n), 5e-4),
    }


def _het_maps(torch, n, lesion=True):
    g = torch.Generator().manual_seed(0)
    u = lambda lo, hi: lo + (hi - lo) * torch.rand(1, n, n, generator=g)  # noqa: E731
    maps = {
        "epidermal_melanin": u(0.005, 0.05),
        "blood": u(0.005, 0.05),
        "so2": u(0.5, 0.95),
        "carotene": u(1e-4, 1e-3),
    }
    if lesion:
        maps.update(lesion_mask=u(0.0, 1.0), lesion_depth_mm=u(0.02, 0.3))
    return maps


def child(cfg: dict) -> dict:
    import torch

    torch.set_num_threads(cfg["threads"])
    import skinoptics as so
    from skinoptics.imaging import Camera, CameraGeometry
    from skinoptics.imaging.dermatoscope import Dermatoscope
    from skinoptics.imaging.scene import SkipRules, reflectance_image

    n = cfg["n"]
    model = so.load_phantom("vct-derma-model2")
    wl = torch.linspace(400, 700, N_WL, dtype=torch.float32)
    skip = SkipRules(**cfg.get("skip", {}))
    kind = cfg["kind"]
    if kind in ("scope", "scope_het"):
        cam = Camera(wl, geometry=CameraGeometry(10.0, (n, n)))
        scope = Dermatoscope(cam, skip=skip, band_tolerance=cfg.get("band", 1e-4), lateral=cfg.get("lateral", True))
        if kind == "scope":
            maps = _pc_maps(torch, n, cam.pixel_pitch_mm)
        else:
            maps = _het_maps(torch, n, lesion=False)
            maps["lesion_mask"] = _pc_maps(torch, n, cam.pixel_pitch_mm)["lesion_mask"]
    else:
        maps = _het_maps(torch, n)
    backward = cfg.get("backward", False)

    def once():
        if backward:
            m = {k: v.clone().requires_grad_() for k, v in maps.items()}
        else:
            m = maps
        with torch.set_grad_enabled(backward):
            if kind in ("scope", "scope_het"):
                out = scope.render(model, m, lesion_depth_mm=0.1)
                y, st = out.linear, out.stats
            else:
                out = reflectance_image(model, wl, m, skip=skip)
                y, st = out.diffuse, out.stats
            if backward:
                y.mean().backward()
                assert all(torch.isfinite(v.grad).all() for v in m.values())
        return st

    setup = vmhwm_mb()
    t0 = time.perf_counter()
    stats = once()
    warm = time.perf_counter() - t0
    times = []
    reps = 1 if warm > cfg["slow_s"] else cfg["repeats"]
    for _ in range(reps):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    return dict(
        times=times,
        warmup_s=warm,
        median_s=statistics.median(times),
        setup_mb=setup,
        peak_mb=vmhwm_mb(),
        stats=_jsonable(stats),
    )


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (int, float, str, bool)) or x is None:
        return x
    return str(x)


# --------------------------------------------------------------------------------------------- parent side
def run_child(cfg: dict, timeout_s: float) -> dict:
    cmd = [sys.executable, __file__, "--child", json.dumps(cfg)]
    env = dict(os.environ, OMP_NUM_THREADS=str(cfg["threads"]))
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return dict(error=f"timed out after {timeout_s:.0f} s")
    if proc.returncode != 0:
        return dict(error=proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"rc {proc.returncode}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall_s"] = time.perf_counter() - t0
    return out


def configs(groups, threads, repeats, slow_s, big=1024):
    base = dict(threads=threads, repeats=repeats, slow_s=slow_s)
    rules = {
        "unique_columns": "unique columns",
        "constant_maps": "constant maps",
        "zero_slabs": "zero slabs",
        "substrate": "semi-infinite substrate",
    }
    out = []
    if "pc" in groups:
        out.append(("pc", "all rules on", dict(base, kind="scope", n=big)))
        for key, label in rules.items():
            out.append(("pc", f"{label} off", dict(base, kind="scope", n=big, skip={key: False})))
        out.append(("pc", "negligible wavelengths off", dict(base, kind="scope", n=big, band=0.0)))
        out.append(("pc", "lateral spread off", dict(base, kind="scope", n=big, lateral=False)))
        out.append(("pc", "all rules off", dict(base, kind="scope", n=big, band=0.0, skip={k: False for k in rules})))
    if "ratio" in groups:
        for lateral in (True, False):
            for n in (64, big):
                out.append(
                    (
                        "ratio",
                        f"{n}², lateral {'on' if lateral else 'off'}",
                        dict(base, kind="scope", n=n, lateral=lateral),
                    )
                )
    if "het" in groups:
        out.append(("het", "spectral solve, forward", dict(base, kind="solve_het", n=big)))
        out.append(("het", "spectral solve, forward+backward", dict(base, kind="solve_het", n=big, backward=True)))
        out.append(
            (
                "het",
                "spectral solve, forward, substrate rule off",
                dict(base, kind="solve_het", n=big, skip={"substrate": False}),
            )
        )
        out.append(("het", "dermatoscope, forward", dict(base, kind="scope_het", n=big)))
        out.append(("het", "dermatoscope, forward+backward", dict(base, kind="scope_het", n=big, backward=True)))
    return out


def environment(threads) -> dict:
    """The machine record of ``skinoptics bench`` plus the load average at the start (the machine is shared)."""
    from skinoptics.experiments.bench import machine_info

    return dict(machine_info(threads), load_average=os.getloadavg())


def fmt(r):
    if "error" in r:
        return f"| {r['error']} | | | | |"
    t = r["times"]
    spread = f"{min(t):.2f}–{max(t):.2f}" if len(t) > 1 else "—"
    return f"| {r['median_s']:.2f} | {spread} | {len(t)} | {r['setup_mb']:.0f} | {r['peak_mb']:.0f} |"


def report(env, results) -> str:
    lines = [
        "# Image-formation benchmark: skip rules, resolution scaling, heterogeneous maps",
        "",
        f"Command: `python benchmarks/imaging_skip.py` ({env['date_utc']} UTC).",
        f"Machine: {env['cpu']}, {env['logical_cores']} cores, torch {env['torch']} (CPU), Python {env['python']}, "
        f"{env['torch_threads']} intra-op thread(s); load average at the start "
        f"{', '.join(f'{x:.1f}' for x in env['load_average'])} (the machine is shared with other sessions).",
        "",
        "Times are medians of all timed renders (seconds; each subprocess renders once to warm up first; with "
        "--rounds every configuration runs once per round, round-robin); peak memory is the subprocess's "
        "VmHWM (MB), set-up = after imports and scene set-up.",
        "",
    ]
    big = env["size"]
    groups = {
        "pc": f"## {big}² piecewise-constant lesion phantom, 31 wavelengths: each skip rule off",
        "ratio": f"## {big}² vs 64² (same phantom and field of view, all rules on)",
        "het": f"## Fully heterogeneous {big}² map set (every pixel different), float32, chunked",
    }
    for g, title in groups.items():
        rows = [(label, r) for (gg, label, _), r in results if gg == g]
        if not rows:
            continue
        lines += [
            title,
            "",
            "| configuration | median s | min–max s | runs | set-up MB | peak MB | solved |",
            "|---|---|---|---|---|---|---|",
        ]
        for label, r in rows:
            st = r.get("stats", {})
            wl = st.get("with_lesion", st)
            solved = (
                f"{wl.get('columns_solved', '?')} columns, {wl.get('slabs_solved', '?')}/{wl.get('slabs', '?')}"
                f" slabs" + (f", {st['wavelengths_solved']}/{st['wavelengths']} λ" if "wavelengths" in st else "")
            )
            lines.append(f"| {label} " + fmt(r) + f" {solved} |")
        lines.append("")
        if g == "ratio":
            by = {label: r for label, r in rows}
            for lat in ("on", "off"):
                a, b = by.get(f"64², lateral {lat}"), by.get(f"{env['size']}², lateral {lat}")
                if a and b and "median_s" in a and "median_s" in b:
                    ratio = b["median_s"] / a["median_s"]
                    lines.append(
                        f"- lateral {lat}: {env['size']}² / 64² time ratio = {ratio:.1f}× (target ≤ 2×: "
                        f"{'met' if ratio <= 2 else 'missed'})."
                    )
            lines.append("")
        if g == "het":
            for label, r in rows:
                if "median_s" not in r:
                    continue
                if "rule off" in label:
                    continue
                target = 2.0 if "backward" in label else 0.5
                lines.append(
                    f"- {label}: {r['median_s']:.2f} s (target ≤ {target} s: "
                    f"{'met' if r['median_s'] <= target else 'missed'}), peak {r['peak_mb']:.0f} MB "
                    f"(target ≤ 2048 MB: {'met' if r['peak_mb'] <= 2048 else 'missed'})."
                )
            lines.append("")
    lines += ["## Reading the numbers", "", NOTES]
    return "\n".join(lines)


NOTES = """- With unique columns on, the piecewise-constant phantom needs only a handful of 1-D solves (the 'solved' column),
  so the time of a 1024² render is spent per pixel, not in the physics: scattering the unique columns back into
  31-wavelength images, the lateral-spread convolution (one kernel per wavelength, ~1000 px wide at this pitch
  and depth, done as real FFTs of a fast size, 4 wavelengths at a time) and the camera integration. Turning
  unique columns off makes every pixel a 1-D solve (> the time-out). The other exact rules (constant maps, zero
  slabs, substrate, negligible wavelengths) change little here because the solve itself is already tiny; their
  saving shows where many columns are solved (the heterogeneous set: compare 'substrate rule off').
- The 1024² / 64² target (≤ 2×) is missed by a wide margin: the per-pixel stages scale with the pixel count. The
  way to meet it would be to integrate each unique column's spectrum to camera RGB before scattering it back and
  to fold the camera weights into the per-wavelength lateral kernels (3 × number-of-lesion-columns convolutions
  instead of 31), which changes what Dermatoscope.render returns (its spectral `reflectance`); not done.
- Heterogeneous maps: every pixel is a Kubelka-Munk solve of up to 13 slabs at 31 wavelengths; on this shared
  2-core CPU with one thread that costs of the order of 0.1–0.3 ms per pixel, so the 1 Mpx targets (0.5 s forward,
  2 s forward + backward) are missed by two to three orders of magnitude; the table gives the 256² times (1/16 of
  a megapixel); 1 Mpx scales linearly in the number of chunks (memory does not grow: chunked, checkpointed).
- Files: `imaging_skip.md` holds the 1024² groups (`python benchmarks/imaging_skip.py --only pc ratio --rounds 2
  --repeats 1 --exclude "unique columns off" "all rules off"`, the two excluded ones kept from a first run with a
  150 s time-out), `imaging_skip_het.md` the heterogeneous set at 256² (`python benchmarks/imaging_skip.py --only het
  --size 256 --rounds 2 --repeats 1 --out benchmarks/imaging_skip_het`).
- Peak memory is the whole process (≈ 0.4 GB of it is Python, torch and the colour data, the 'set-up' column).
- The machine is shared with other sessions running tests; the load average is given above and the spread of the
  repeats shows how much it moved the times."""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--only", nargs="+", choices=("pc", "ratio", "het"), default=["pc", "ratio", "het"])
    ap.add_argument("--threads", type=int, default=1, help="intra-op threads per run (default 1)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--slow-s", type=float, default=20.0, help="time a configuration once if its warm-up is slower")
    ap.add_argument("--timeout-s", type=float, default=240.0, help="per configuration")
    ap.add_argument("--rounds", type=int, default=1, help="round-robin rounds over the configurations (times pooled)")
    ap.add_argument("--exclude", nargs="*", default=[], help="skip configurations whose label contains one of these")
    ap.add_argument("--match", nargs="*", default=[], help="only configurations whose label contains one of these")
    ap.add_argument("--size", type=int, default=1024, help="big image side (default 1024; smaller for a smoke run)")
    ap.add_argument("--out", default=str(HERE / "imaging_skip"), help="output stem (.md and .json)")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    env = dict(environment(args.threads), size=args.size)
    todo = [
        c
        for c in configs(args.only, args.threads, args.repeats, args.slow_s, args.size)
        if not (args.exclude and any(x in c[1] for x in args.exclude))
        and (not args.match or any(x in c[1] for x in args.match))
    ]
    merged_runs: dict[int, dict] = {}
    # rounds: every configuration once per round (round-robin), so that slow drifts of a shared machine's load
    # hit all configurations alike; the times of all rounds are pooled
    for rnd in range(args.rounds):
        for i, (group, label, cfg) in enumerate(todo):
            if i in merged_runs and "error" in merged_runs[i]:
                continue
            r = run_child(cfg, args.timeout_s)
            if i in merged_runs and "error" not in r:
                prev_r = merged_runs[i]
                r["times"] = prev_r["times"] + r["times"]
                r["median_s"] = statistics.median(r["times"])
                r["peak_mb"] = max(prev_r["peak_mb"], r["peak_mb"])
                r["setup_mb"] = max(prev_r["setup_mb"], r["setup_mb"])
            merged_runs[i] = r
            print(
                f"round {rnd + 1} {group:6s} {label:40s} "
                + (r["error"] if "error" in r else f"{r['median_s']:.2f} s  peak {r['peak_mb']:.0f} MB"),
                flush=True,
            )
    results = [((g, label, cfg), merged_runs[i]) for i, (g, label, cfg) in enumerate(todo)]
    out = Path(args.out)
    prev = json.loads(out.with_suffix(".json").read_text()) if out.with_suffix(".json").exists() else {}
    merged = {k: v for k, v in prev.get("results", {}).items()}
    merged.update({f"{g}/{label}": dict(config=cfg, **r) for (g, label, cfg), r in results})
    out.with_suffix(".json").write_text(json.dumps(dict(environment=env, results=merged), indent=1))
    all_results = [((k.split("/", 1)[0], k.split("/", 1)[1], v["config"]), v) for k, v in merged.items()]
    out.with_suffix(".md").write_text(report(env, all_results) + "\n")
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
