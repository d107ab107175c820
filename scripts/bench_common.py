"""Shared helpers for scripts/bench-*: run the binary, read summaries,
replace a marked section of docs/performance.md."""

import datetime
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# BIOFILM_EXE pins a copy of the binary for studies that outlive a rebuild.
EXE = Path(os.environ.get("BIOFILM_EXE", ROOT / "target" / "release" / "biofilm"))


def mpi_env():
    env = dict(os.environ)
    env.update(
        OMPI_ALLOW_RUN_AS_ROOT="1",
        OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
        OMPI_MCA_btl_vader_single_copy_mechanism="none",
        # Waiting ranks yield their core (runs side by side share the cores).
        OMPI_MCA_mpi_yield_when_idle="1",
    )
    return env


def scaled_axis(points, cells, k):
    cells = [max(1, round(c * k)) for c in cells]
    return f"{{points={points},cells={cells}}}"


def block_sets(k):
    """cases/fsi-block-3d.toml with every `cells` entry times k (5.4e5 unknowns at k = 4), one step."""
    return [
        "mesh.x=" + scaled_axis([0.0, 0.4, 0.6, 1.2], [6, 4, 8], k),
        "mesh.y=" + scaled_axis([0.0, 0.25, 0.5], [4, 4], k),
        "mesh.z=" + scaled_axis([0.0, 0.1, 0.3, 0.4], [2, 4, 2], k),
        "time.t_end=0.05",
    ]


def transport_sets(k):
    """cases/mass-conservation.toml, 3D, every `cells` entry times k (5e5 unknowns at k = 8.5)."""
    return [
        "mesh.x=" + scaled_axis([0.0, 0.01], [8], k),
        "mesh.y=" + scaled_axis([0.0, 0.002, 0.01], [4, 8], k),
        "mesh.z=" + scaled_axis([0.0, 0.01], [8], k),
        "time.t_end=200.0",
    ]


def run(case, sets=(), petsc=(), ranks=1):
    """Run a case; return its summary."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [str(EXE), "run", str(ROOT / case), "-o", out, "-q"]
        for s in sets:
            cmd += ["--set", s]
        if petsc:
            cmd += ["--", *petsc]
        if ranks > 1:
            cmd = ["mpirun", "--oversubscribe", "--bind-to", "none", "-n", str(ranks)] + cmd
        subprocess.run(cmd, check=True, env=mpi_env())
        return json.loads((Path(out) / "summary.json").read_text())


def machine():
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def write_section(name, body, doc="performance.md"):
    """Replace (or append) the section between markers named `name` in
    docs/`doc`."""
    doc = ROOT / "docs" / doc
    text = doc.read_text() if doc.exists() else "# Performance\n\nMeasured by the scripts/bench-* scripts; each replaces its own section.\n"
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    stamp = datetime.date.today().isoformat()
    block = f"{start}\n_Measured {stamp} on {machine()}._\n\n{body.strip()}\n{end}"
    if start in text and end in text:
        a, b = text.index(start), text.index(end) + len(end)
        text = text[:a] + block + text[b:]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.parent.mkdir(exist_ok=True)
    tmp = doc.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(doc)


def crossings(t, y):
    """Upward crossings of the mean of the second half (the signal must have
    been a twentieth of its range below it since the last one, so that
    ripples do not count), interpolated in time: (index, time)."""
    half = len(y) // 2
    level = sum(y[half:]) / (len(y) - half)
    band = 0.05 * (max(y[half:]) - min(y[half:]))
    out, armed = [], False
    for k in range(1, len(y)):
        armed |= y[k - 1] < level - band
        if armed and y[k - 1] < level <= y[k]:
            out.append((k, t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1])))
            armed = False
    return out


def periodic_of_rows(rows, t_from, periods=2):
    """The twelve quantities as Turek & Hron define them, from time-series
    rows (dicts of the CSV columns): over the last period of each signal,
    mean = (max + min)/2 and amplitude = (max - min)/2; the frequency over
    the last `periods` periods. Only the rows after `t_from` (the settled
    window) are used."""
    t_all = [float(r["time"]) for r in rows]
    out = {}
    for q in ("ux_A", "uy_A", "drag", "lift"):
        t = [x for x in t_all if x >= t_from]
        y = [float(r[q]) for r, x in zip(rows, t_all) if x >= t_from]
        c = crossings(t, y)
        if len(c) < periods + 1:
            continue
        last = y[c[-2][0]:c[-1][0] + 1]
        out[f"{q}_mean"] = 0.5 * (max(last) + min(last))
        out[f"{q}_amplitude"] = 0.5 * (max(last) - min(last))
        out[f"{q}_frequency"] = periods / (c[-1][1] - c[-1 - periods][1])
    return out
