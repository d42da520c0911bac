"""Fuzz campaign of ``plan-from-map``: hostile inputs of every kind, run against the user contract.

Run from the repository root::

    python -m benchmarks.fuzz --out fuzz-out [--cases 400] [--seed 0] [--jobs 2]
                              [--timeout 120] [--memory-mb 3072]

Every case is a folder of input files and a command line, generated from a seed:

- ``scene``: grammar-based mutations of valid scene files (boxes, cylinders, prisms, a mesh, an
  occupancy grid, waypoints, start/goal, a dog trajectory CSV): hostile numbers (10**400, 1e300,
  NaN, -0.0, text, ...), deleted, repeated, misspelt and retyped keys, deep nesting, cut or
  garbled text, and mutations of the files a scene names (mesh, map, CSV);
- ``map``: bare ROS map YAMLs with mutated fields and hostile images (truncated, empty, a header
  claiming 100,000 x 100,000 pixels, 16-bit, transparent, noise);
- ``cli``: command lines from the option grammar with hostile values (points, speeds, seeds,
  team files, ``--out`` targets such as a file, a foreign folder, a folder holding the input, a
  name too long for the file system);
- ``signal``: valid runs interrupted by SIGINT at a random moment, or killed by SIGKILL and then
  run again into the same folder.

Each runs as ``python -m planner.cli`` in a subprocess under an address-space limit
(``resource.setrlimit(RLIMIT_AS)``) and a timeout, and is judged by :func:`judge`: exit 2 with
exactly one stderr line naming a file or option and the field, and nothing written; exit 3 with a
report whose reason is not empty; exit 0 with an ``ok`` report; exit 130 after SIGINT with nothing
changed; never exit 1, a traceback, a death by signal, a hang, or a deleted or changed input.

Writes ``OUT/cases.json`` (every case: kind, mutation, command, exit code, verdict, seconds, peak
memory), ``OUT/summary.json`` (counts per kind and verdict, this machine's resource limits) and
``OUT/fuzz_verdicts.png``, ``OUT/fuzz_cost.png``. Asserts nothing; ``tests/fuzz/`` runs a seeded
slice and asserts that every case keeps the contract.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
KINDS = ("scene", "map", "cli", "signal")


# ----------------------------------------------------------------------------------------------
# a tiny YAML emitter that can write what a user can: repeated keys and raw tokens
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Raw:
    """A scalar written exactly as given (``1e-5``, ``.nan``, ``10**400`` in digits)."""

    text: str


@dataclass
class Pairs:
    """A mapping as a list of ``(key, value)``, so a key may appear twice."""

    items: list[tuple[str, Any]]


def emit(value: Any) -> str:
    """Flow-style YAML of ``value`` (Pairs, lists, Raw, str, numbers, bool, None)."""
    if isinstance(value, Raw):
        return value.text
    if isinstance(value, Pairs):
        return "{" + ", ".join(f"{k}: {emit(v)}" for k, v in value.items) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(emit(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def emit_document(doc: Pairs) -> str:
    """A scene file: one block line per top-level key, obstacles one per line."""
    lines = []
    for key, value in doc.items:
        if isinstance(value, list) and key == "obstacles" and value:
            lines.append(f"{key}:")
            lines.extend(f"  - {emit(v)}" for v in value)
        else:
            lines.append(f"{key}: {emit(value)}")
    return "\n".join(lines) + "\n"


def _pairs(d: dict) -> Pairs:
    return Pairs([(k, _pairs(v) if isinstance(v, dict) else
                   [(_pairs(x) if isinstance(x, dict) else x) for x in v]
                   if isinstance(v, list) else v) for k, v in d.items()])


# ----------------------------------------------------------------------------------------------
# hostile values
# ----------------------------------------------------------------------------------------------
HOSTILE_SCALARS: tuple[Any, ...] = (
    0, -1, Raw("-0.0"), Raw("1e-300"), Raw("1e-5"), Raw("1e300"), Raw("1.0e+155"), Raw("1e15"),
    Raw("1" + "0" * 400), Raw("-1" + "0" * 400), Raw(".nan"), Raw(".inf"), Raw("-.inf"),
    "abc", True, None, [], Pairs([]), 2**63, -(2**63), Raw("0x10"), Raw("1_000"), 1.0e6,
    1.0e6 + 1.0, Raw("1e5x"), Raw("'1.0'"), Raw("~"), Raw("!!binary aGVsbG8="), "x" * 5000,
    Raw("2001-12-14"), Raw("0o17"), Raw("+.5"), Raw("1" * 5000),
)


def hostile_scalar(rng: random.Random) -> Any:
    return rng.choice(HOSTILE_SCALARS)


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path into a Pairs/list tree (keys by index into Pairs.items)."""
    out = [prefix]
    if isinstance(value, Pairs):
        for i, (_, v) in enumerate(value.items):
            out += _paths(v, prefix + (("p", i),))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, prefix + (("l", i),))
    return out


def _get(tree: Any, path: tuple) -> Any:
    for kind, i in path:
        tree = tree.items[i][1] if kind == "p" else tree[i]
    return tree


def _set(tree: Any, path: tuple, value: Any) -> None:
    parent = _get(tree, path[:-1])
    kind, i = path[-1]
    if kind == "p":
        parent.items[i] = (parent.items[i][0], value)
    else:
        parent[i] = value


def _typo(word: str, rng: random.Random) -> str:
    if len(word) < 2:
        return word + "x"
    i = rng.randrange(len(word) - 1)
    return word[:i] + word[i + 1] + word[i] + word[i + 2:]


def mutate_tree(doc: Pairs, rng: random.Random) -> str:
    """One grammar mutation of a scene tree, in place; returns its name."""
    paths = [p for p in _paths(doc) if p]
    path = rng.choice(paths)
    parent = _get(doc, path[:-1])
    kind, i = path[-1]
    ops = ["value", "value", "value", "delete", "retype", "nest"]
    ops += ["duplicate", "typo"] if kind == "p" else []
    ops += ["grow"] if isinstance(_get(doc, path), list) else []
    op = rng.choice(ops)
    if op == "value":
        _set(doc, path, hostile_scalar(rng))
    elif op == "delete":
        if kind == "p":
            del parent.items[i]
        else:
            del parent[i]
    elif op == "duplicate":
        key, _ = parent.items[i]
        parent.items.append((key, hostile_scalar(rng) if rng.random() < 0.5 else []))
    elif op == "typo":
        key, v = parent.items[i]
        parent.items[i] = (_typo(key, rng), v)
    elif op == "retype":
        v = _get(doc, path)
        _set(doc, path, [v] if not isinstance(v, list) else Pairs([("x", v)]))
    elif op == "nest":
        _set(doc, path, Raw("[" * rng.choice((50, 900, 5000)) + "]" * rng.choice((0, 50))))
    else:
        v = _get(doc, path)
        _set(doc, path, v * rng.choice((3, 1000, 20000)))
    return f"{op} {'/'.join(str(x[1]) for x in path)}"


def mutate_text(text: str, rng: random.Random) -> tuple[bytes, str]:
    """A textual mutation: cut, garbled bytes, tabs, a BOM, NUL, non-UTF-8."""
    op = rng.choice(("cut", "bytes", "tab", "bom", "nul", "latin1", "swap-lines"))
    data = text.encode()
    if op == "cut":
        data = data[:rng.randrange(max(len(data), 1))]
    elif op == "bytes":
        k = rng.randrange(max(len(data), 1))
        data = data[:k] + bytes(rng.randrange(256) for _ in range(8)) + data[k:]
    elif op == "tab":
        data = data.replace(b"  ", b"\t", 1)
    elif op == "bom":
        data = b"\xef\xbb\xbf" + data
    elif op == "nul":
        data = data.replace(b":", b":\x00", 1)
    elif op == "latin1":
        data = data.replace(b"name: ", "name: caf\xe9 ".encode("latin-1"), 1)
    else:
        lines = text.splitlines()
        rng.shuffle(lines)
        data = ("\n".join(lines) + "\n").encode()
    return data, f"text {op}"


# ----------------------------------------------------------------------------------------------
# files the scenes name
# ----------------------------------------------------------------------------------------------
def png(width: int, height: int, grey: int = 254, *, bit_depth: int = 8,
        fake_size: bool = False) -> bytes:
    """A grey PNG; ``fake_size``: only a header claiming ``width x height`` (a bomb)."""
    def chunk(tag: bytes, body: bytes) -> bytes:
        return (len(body).to_bytes(4, "big") + tag + body
                + zlib.crc32(tag + body).to_bytes(4, "big"))

    head = chunk(b"IHDR", width.to_bytes(4, "big") + height.to_bytes(4, "big")
                 + bytes([bit_depth, 0, 0, 0, 0]))
    if fake_size:
        raw = b"\x00" * 64
    else:
        row = b"\x00" + bytes([grey]) * (width * bit_depth // 8)
        raw = row * height
    return (b"\x89PNG\r\n\x1a\n" + head + chunk(b"IDAT", zlib.compress(raw))
            + chunk(b"IEND", b""))


def walled_png(width: int = 120, height: int = 100) -> bytes:
    """A free map (0.05 m cells) with a wall across it at one third and a 3.25 m door
    (wide enough for the rigid reference formation)."""
    rows = []
    for r in range(height):
        row = bytearray([254] * width)
        if abs(r - height // 2) > 32:
            row[width // 3] = row[width // 3 + 1] = 0
        rows.append(b"\x00" + bytes(row))
    head = (width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0]))

    def chunk(tag: bytes, body: bytes) -> bytes:
        return (len(body).to_bytes(4, "big") + tag + body
                + zlib.crc32(tag + body).to_bytes(4, "big"))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head)
            + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b""))


def hostile_image(rng: random.Random) -> tuple[bytes, str]:
    good = walled_png()
    op = rng.choice(("truncated", "empty", "bomb", "sixteen-bit", "noise", "one-pixel", "text",
                     "wide"))
    data = {"truncated": lambda: good[:rng.randrange(8, len(good))],
            "empty": lambda: b"",
            "bomb": lambda: png(100_000, 100_000, fake_size=True),
            "sixteen-bit": lambda: png(40, 40, bit_depth=16),
            "noise": lambda: bytes(rng.randrange(256) for _ in range(2000)),
            "one-pixel": lambda: png(1, 1),
            "text": lambda: b"P2\n# not really\n",
            "wide": lambda: png(20000, 1)}[op]()
    return data, f"image {op}"


def dog_csv(rng: random.Random | None = None) -> tuple[str, str]:
    t = [0.1 * k for k in range(121)]
    rows = [[f"{a:.2f}", f"{0.25 * a:.4f}", "0.0"] for a in t]
    name = "valid"
    if rng is not None:
        op = rng.choice(("jump", "nan", "unsorted", "one-row", "header", "huge-time", "text",
                         "empty", "columns"))
        name = op
        k = rng.randrange(1, len(rows) - 1)
        if op == "jump":
            for r in rows[k:]:
                r[1] = f"{float(r[1]) + 4.7:.4f}"
        elif op == "nan":
            rows[k][2] = "nan"
        elif op == "unsorted":
            rows[k], rows[k + 1] = rows[k + 1], rows[k]
        elif op == "one-row":
            rows = rows[:1]
        elif op == "huge-time":
            rows[-1][0] = "1e12"
        elif op == "text":
            rows[k][1] = "east"
        elif op == "empty":
            rows = []
        elif op == "columns":
            rows[k] = rows[k][:2]
    header = "t,x,y" if name != "header" else "time,x"
    return header + "\n" + "\n".join(",".join(r) for r in rows) + "\n", name


# ----------------------------------------------------------------------------------------------
# cases
# ----------------------------------------------------------------------------------------------
@dataclass
class Case:
    """One generated run: input files (name -> bytes) and the command's arguments."""

    kind: str
    mutation: str
    files: dict[str, bytes]
    argv: list[str]
    signal_plan: tuple[str, float] | None = None
    """``("SIGINT" | "SIGKILL", seconds after start)``, or None."""
    quiet: bool = True


def _seed_scenes() -> list[tuple[dict, dict[str, bytes]]]:
    """Valid scene files (as dicts) with the files they name."""
    mesh = (REPO / "environments" / "scenes" / "doorway.stl").read_bytes()
    csv_text, _ = dog_csv()
    boxes = {"name": "boxes", "bounds": {"min": [-3, -4, 0], "max": [10, 4, 3]},
             "obstacles": [{"type": "box", "center": [6.0, -2.9, 1.5], "size": [1.0, 4.2, 3.0],
                            "yaw": 0.1},
                           {"type": "cylinder", "center": [3.0, 2.6, 1.5], "radius": 0.3,
                            "height": 3.0}],
             "quadruped": {"waypoints": [[0.0, 0.0], [4.0, 0.0]], "speed": 0.3}}
    prism = {"name": "prism", "bounds": {"min": [-3, -4, 0], "max": [10, 4, 3]},
             "obstacles": [{"type": "prism", "polygon": [[4, 2], [6, 2], [6, 3.5], [4, 3.5]],
                            "z": [0.0, 2.5]}],
             "quadruped": {"start": [0.0, 0.0], "goal": [5.0, -1.0], "speed": 0.3},
             "team": {"clearance": 0.12, "lambda_min": 0.35}}
    mesh_scene = {"name": "mesh", "bounds": {"min": [-4, -4, 0], "max": [8, 4, 3]},
                  "obstacles": [{"type": "mesh", "file": "wall.stl", "scale": 1.0,
                                 "translation": [1.0, 0.0, 0.0], "yaw": 0.0}],
                  "quadruped": {"waypoints": [[-2.0, 0.0], [4.0, 0.0]]}}
    grid = {"name": "grid", "obstacles": [{"type": "occupancy_grid", "file": "map.yaml",
                                           "height": 2.5, "unknown": "occupied"}],
            "bounds": {"min": [0, 0, 0], "max": [6, 5, 3]},
            "quadruped": {"start": [1.2, 2.5], "goal": [4.2, 2.5]}}
    traj = {"name": "traj", "quadruped": {"trajectory": "dog.csv"}}
    map_yaml = b"image: map.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n" \
               b"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    return [(boxes, {}), (prism, {}), (mesh_scene, {"wall.stl": mesh}),
            (grid, {"map.yaml": map_yaml, "map.png": walled_png()}),
            (traj, {"dog.csv": csv_text.encode()})]


def scene_case(rng: random.Random) -> Case:
    data, extra = rng.choice(_seed_scenes())
    doc = _pairs(data)
    files = dict(extra)
    roll = rng.random()
    if roll < 0.6:
        names = [mutate_tree(doc, rng) for _ in range(rng.choice((1, 1, 2, 3)))]
        text, mutation = emit_document(doc).encode(), "; ".join(names)
    elif roll < 0.8:
        text, mutation = mutate_text(emit_document(doc), rng)
    else:
        text, mutation = emit_document(doc).encode(), ""
        if "dog.csv" in files:
            csv_text, mutation = dog_csv(rng)
            files["dog.csv"] = csv_text.encode()
        elif "map.png" in files:
            files["map.png"], mutation = hostile_image(rng)
        elif "wall.stl" in files:
            cut = files["wall.stl"][:rng.randrange(len(files["wall.stl"]))]
            files["wall.stl"], mutation = cut, "mesh truncated"
        else:
            names = [mutate_tree(doc, rng)]
            text, mutation = emit_document(doc).encode(), names[0]
    files["scene.yaml"] = text
    return Case("scene", mutation or "none", files, ["scene.yaml"])


def map_case(rng: random.Random) -> Case:
    fields = Pairs([("image", "map.png"), ("resolution", 0.05), ("origin", [0.0, 0.0, 0.0]),
                    ("negate", 0), ("occupied_thresh", 0.65), ("free_thresh", 0.196),
                    ("mode", "trinary")])
    image, mutation = walled_png(), ""
    if rng.random() < 0.5:
        mutation = mutate_tree(fields, rng)
    else:
        image, mutation = hostile_image(rng)
    text = "\n".join(f"{k}: {emit(v)}" for k, v in fields.items) + "\n"
    route = rng.choice((["--start", "1.2,2.5", "--goal", "4.2,2.5"],
                        ["--waypoints", "1.2,2.5;4.2,2.5"], []))
    return Case("map", mutation, {"map.yaml": text.encode(), "map.png": image},
                ["map.yaml", *route])


_POINT_VALUES = ("0,0", "1,2,3", "", "nan,0", "1e400,0", "0,1e15", "a,b", "1;2", " 1 , 2 ",
                 "-0.0,-0.0", "1e-320,0", "0x1,0", "∞,0", ",", "1,,2")


def _hostile_option(rng: random.Random, files: dict[str, bytes]) -> list[str]:
    opt = rng.choice(("--start", "--goal", "--waypoints", "--speed", "--seed", "--replans",
                      "--planner", "--tracker", "--disturbances", "--export", "--team",
                      "--out", "--out", "-O", "--unknown"))
    if opt in ("--start", "--goal"):
        return [opt, rng.choice(_POINT_VALUES)]
    if opt == "--waypoints":
        n = rng.choice((0, 1, 2, 5, 3000))
        pts = ";".join(rng.choice(_POINT_VALUES + ("1,0", "2,0.5")) for _ in range(n))
        return [opt, pts]
    if opt in ("--speed", "--seed", "--replans"):
        return [opt, rng.choice(("-1", "0", "1e-300", "1e300", "nan", "inf", "x", "2e32",
                                 "4294967296", "1" + "0" * 400, "0.5", "3"))]
    if opt == "--planner":
        return [opt, rng.choice(("quintic", "nlp", "mpc", "ompl", "QUINTIC", ""))]
    if opt == "--tracker":
        return [opt, rng.choice(("px4", "mpc", "pid"))]
    if opt == "--disturbances":
        return [opt, rng.choice(("none", "lab", "dog", "lab+dog", "storm"))]
    if opt == "--export":
        return [opt, rng.choice(("px4", "local,px4", "px4,,px4", "nope", ""))]
    if opt == "--team":
        body = rng.choice(("lambda_min: 1.5\n", "d_sep: 3.0\n", "l0: " + "1" * 500 + "\n",
                           "lambda_min: 0.3\nlambda_min: 0.4\n", "interior: [[0.1, 0], "
                           "[0.2, 0]]\n", "- 1\n", "r_dog: 1e-5\n", "team: {v_max: 1e-300}\n",
                           "\x00\x01", "clearance: 0.12\n"))
        files["team.yaml"] = body.encode()
        return [opt, "team.yaml"]
    if opt == "--out":
        target = rng.choice(("file", "foreign", "holds-input", "long", "nested", "dot",
                             "previous-with-extra"))
        return ["--out", _out_target(target, files)]
    if opt == "-O":
        return ["-O", rng.choice(("knot_spacing=1e-5", "nope=1", "max_iter=-1", "=", "a"))]
    return ["--unknown-option"]


def _out_target(target: str, files: dict[str, bytes]) -> str:
    if target == "file":
        files["out.txt"] = b"mine"
        return "out.txt"
    if target == "foreign":
        files["thesis/chapter1.tex"] = b"..."
        return "thesis"
    if target == "holds-input":
        files["run/report.json"] = b"{}"
        files["run/scene.yaml"] = files.get("scene.yaml", b"")
        return "run"
    if target == "previous-with-extra":
        files["prev/report.json"] = b"{}"
        files["prev/notes.txt"] = b"mine"
        return "prev"
    if target == "long":
        return "o" * 300
    if target == "nested":
        return "a/b/c/out"
    return "."


def cli_case(rng: random.Random) -> Case:
    data, extra = _seed_scenes()[0]
    files = dict(extra)
    files["scene.yaml"] = emit_document(_pairs(data)).encode()
    argv = ["scene.yaml"]
    picked = []
    for _ in range(rng.choice((1, 1, 2, 3))):
        opt = _hostile_option(rng, files)
        picked.append(" ".join(o[:20] for o in opt))
        argv += opt
    if "run/scene.yaml" in files and rng.random() < 0.5:
        argv[0] = "run/scene.yaml"
    return Case("cli", "; ".join(picked), files, argv, quiet=rng.random() < 0.7)


def signal_case(rng: random.Random) -> Case:
    data, extra = _seed_scenes()[0]
    files = dict(extra)
    files["scene.yaml"] = emit_document(_pairs(data)).encode()
    if rng.random() < 0.5:
        files["out/report.json"] = b'{"status": "ok"}'  # a previous run to be replaced
    sig = rng.choice(("SIGINT", "SIGINT", "SIGKILL"))
    # From 0.1 s: the first ~40 ms are the interpreter starting, before any code of ours runs.
    delay = rng.uniform(0.1, 2.5)
    return Case("signal", f"{sig} after {delay:.2f} s", files, ["scene.yaml", "--out", "out"],
                signal_plan=(sig, delay))


GENERATORS: dict[str, Callable[[random.Random], Case]] = {
    "scene": scene_case, "map": map_case, "cli": cli_case, "signal": signal_case}


def generate(n: int, seed: int, kinds: Sequence[str] = KINDS) -> list[Case]:
    """``n`` cases, reproducible from ``seed``, the kinds in turn."""
    rng = random.Random(seed)
    return [GENERATORS[kinds[k % len(kinds)]](random.Random(rng.getrandbits(64)))
            for k in range(n)]


# ----------------------------------------------------------------------------------------------
# running and judging
# ----------------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """What one case did and whether it kept the contract."""

    kind: str
    mutation: str
    argv: list[str]
    returncode: int | None
    seconds: float
    peak_mb: float
    stderr: list[str]
    problems: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        return "ok" if not self.problems else self.problems[0].split(":")[0]


def _snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root``: relative path -> content hash (or 'dir')."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            try:
                with open(p, "rb") as fh:
                    out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
            except OSError:
                out[os.path.relpath(p, root)] = "unreadable"
    return out


def _run(argv: list[str], cwd: Path, timeout: float, memory_bytes: int,
         signal_plan: tuple[str, float] | None) -> tuple[int | None, float, float, str, bool]:
    """Run the command; returns (code, seconds, peak MB, stderr, timed out)."""
    env = dict(os.environ, MPLBACKEND="Agg")
    err_path = cwd.parent / f"{cwd.name}.stderr"
    with open(err_path, "wb") as err, open(os.devnull, "wb") as null:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "planner.cli", *argv], cwd=cwd, env=env,
                                stdout=null, stderr=err, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        # Set from outside (no preexec_fn: this runs in threads): the interpreter's start is
        # all that runs before the limit holds.
        resource.prlimit(proc.pid, resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        timed_out = threading.Event()

        def kill_group(sig: int) -> None:
            try:
                os.killpg(proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

        def on_timeout() -> None:
            timed_out.set()
            kill_group(signal.SIGKILL)

        timers = [threading.Timer(timeout, on_timeout)]
        if signal_plan is not None:
            timers.append(threading.Timer(signal_plan[1], lambda: os.kill(
                proc.pid, getattr(signal, signal_plan[0]))))
        for t in timers:
            t.start()
        _, status, usage = os.wait4(proc.pid, 0)
        for t in timers:
            t.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
        seconds = time.perf_counter() - t0
    text = err_path.read_text(encoding="utf-8", errors="replace")
    err_path.unlink()
    return proc.returncode, seconds, usage.ru_maxrss / 1024.0, text, timed_out.is_set()


_ERROR_LINE = re.compile(r"^plan-from-map: error: .+: .+")
#: An option named in a message (``--speed``, ``-O``, argparse's ``argument --x``).
_OPTION = re.compile(r"(^|[\s:'(])-{1,2}[A-Za-z]")


def names_place(line: str, case: Case) -> bool:
    """The exit-2 line has the form ``plan-from-map: error: WHERE: PROBLEM`` and WHERE names a
    file of the case or an option."""
    if not _ERROR_LINE.match(line):
        return False
    body = line[len("plan-from-map: error: "):]
    where = body.rsplit(": ", 1)[0]
    files = {Path(n).name for n in case.files} | {Path(n).parts[0] for n in case.files}
    return bool(_OPTION.search(where) or any(f in where for f in files)
                or "unrecognized arguments" in body)


def judge(case: Case, code: int | None, stderr: str, timed_out: bool, before: dict[str, str],
          after: dict[str, str], work: Path) -> list[str]:
    """The contract's verdicts on one run (empty: kept). Each starts with a short tag."""
    problems = []
    lines = stderr.splitlines()
    sig = case.signal_plan[0] if case.signal_plan else None
    inputs = {k: v for k, v in before.items() if v != "dir" and not _is_output(k, case)}
    lost = [k for k, v in inputs.items() if after.get(k) != v]
    if lost:
        problems.append(f"input-changed: {', '.join(sorted(lost)[:3])}")
    if timed_out:
        return problems + ["hang: killed after the timeout"]
    if "Traceback (most recent call last)" in stderr:
        problems.append("traceback: " + next((s for s in reversed(lines) if s.strip()), ""))
    if code is not None and code < 0 and not (sig == "SIGKILL" and code == -signal.SIGKILL):
        problems.append(f"signal-death: {signal.Signals(-code).name}")
    if code == 1:
        problems.append("exit-1: " + (lines[-1] if lines else ""))
    if code == 2:
        if len(lines) != 1:
            problems.append(f"exit-2-lines: {len(lines)} stderr lines")
        elif not names_place(lines[0], case):
            problems.append(f"exit-2-unnamed: {lines[0][:120]}")
        if after != before:
            new = sorted(set(after) - set(before))
            problems.append(f"exit-2-wrote: {', '.join(new[:3]) or 'changed files'}")
    if code == 130:
        if sig != "SIGINT":
            problems.append("exit-130-unasked")
        if after != before:
            problems.append("exit-130-changed: the folder changed after an interrupt")
    if code in (0, 3):
        problems += _judge_report(case, code, work)
    if code not in (0, 1, 2, 3, 130) and code is not None and code >= 0:
        problems.append(f"exit-{code}: unexpected exit code")
    return problems


def _is_output(rel: str, case: Case) -> bool:
    """Pre-existing files a run may replace: a previous run's own folder."""
    return rel.startswith("out/") and case.kind == "signal"


def _judge_report(case: Case, code: int, work: Path) -> list[str]:
    out = _out_dir(case, work)
    try:
        report = json.loads((out / "report.json").read_text())
    except (OSError, ValueError):
        return [f"no-report: exit {code} without a readable report.json in {out.name}"]
    status = report.get("status")
    if code == 0 and status != "ok":
        return [f"report-mismatch: exit 0 with status {status}"]
    if code == 3 and (status not in ("infeasible", "failed") or not report.get("reason")):
        return [f"report-mismatch: exit 3 with status {status} and no reason"]
    stale = [p.name for p in out.parent.iterdir() if ".partial-" in p.name or ".old-" in p.name]
    if stale:
        return [f"stale-staging: {stale[0]}"]
    return []


def _out_dir(case: Case, work: Path) -> Path:
    """The folder the run writes: the last ``--out`` (argparse keeps the last)."""
    argv, out = case.argv, "plan-out"
    for k, a in enumerate(argv):
        if a in ("--out", "-o") and k + 1 < len(argv):
            out = argv[k + 1]
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
    return work / out


def run_case(case: Case, root: Path, index: int, *, timeout: float = 120.0,
             memory_bytes: int = 3 * 2**30, planner: str = "quintic") -> Outcome:
    """Write the case's files under ``root/<index>``, run it, judge it, clean up."""
    work = root / f"case-{index:05d}"
    work.mkdir(parents=True)
    for name, data in case.files.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    extra = [] if "--planner" in case.argv else ["--planner", planner]
    argv = [*case.argv, *extra, "--no-plots", *(["-q"] if case.quiet else [])]
    before = _snapshot(work)
    code, seconds, peak, stderr, timed_out = _run(argv, work, timeout, memory_bytes,
                                                  case.signal_plan)
    after = _snapshot(work)
    problems = judge(case, code, stderr, timed_out, before, after, work)
    if case.signal_plan and case.signal_plan[0] == "SIGKILL" and not problems:
        problems += _rerun_after_kill(case, argv, work, timeout, memory_bytes)
    shutil.rmtree(work, ignore_errors=True)
    return Outcome(case.kind, case.mutation, argv, code, seconds, peak,
                   stderr.splitlines()[-3:], problems)


def _rerun_after_kill(case: Case, argv: list[str], work: Path, timeout: float,
                      memory_bytes: int) -> list[str]:
    """After a SIGKILL, the next run into the same folder must clean the killed run's leftovers."""
    code, _, _, stderr, timed_out = _run(argv, work, timeout, memory_bytes, None)
    left = [p.name for p in work.iterdir() if ".partial-" in p.name or ".old-" in p.name]
    if timed_out or code not in (0, 3) or left:
        return [f"after-kill: rerun exit {code}, left {left[:2]}, "
                f"{(stderr.splitlines() or [''])[-1][:100]}"]
    return []


def run_campaign(cases: Sequence[Case], root: Path, *, jobs: int = 2, timeout: float = 120.0,
                 memory_bytes: int = 3 * 2**30, planner: str = "quintic") -> list[Outcome]:
    """Run every case (``jobs`` at a time) in folders under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(run_case, c, root, k, timeout=timeout,
                               memory_bytes=memory_bytes, planner=planner)
                   for k, c in enumerate(cases)]
        return [f.result() for f in futures]


# ----------------------------------------------------------------------------------------------
# the long run: files and figures
# ----------------------------------------------------------------------------------------------
def summarise(outcomes: Sequence[Outcome], memory_bytes: int) -> dict[str, Any]:
    from environments.resources import ResourceLimits, machine_limits

    by_kind: dict[str, dict[str, int]] = {}
    codes: dict[str, dict[str, int]] = {}
    for o in outcomes:
        by_kind.setdefault(o.kind, {}).setdefault(o.verdict, 0)
        by_kind[o.kind][o.verdict] += 1
        codes.setdefault(o.kind, {}).setdefault(str(o.returncode), 0)
        codes[o.kind][str(o.returncode)] += 1
    seconds = sorted(o.seconds for o in outcomes)
    return {"cases": len(outcomes), "kept": sum(not o.problems for o in outcomes),
            "verdicts": by_kind, "exit_codes": codes,
            "median_s": seconds[len(seconds) // 2] if seconds else None,
            "max_s": seconds[-1] if seconds else None,
            "max_peak_mb": max((o.peak_mb for o in outcomes), default=None),
            "address_space_limit_bytes": memory_bytes,
            "limits_under_that_address_space": ResourceLimits(0.5 * memory_bytes).describe(),
            "limits_of_this_machine": machine_limits().describe(),
            "cpu_count": os.cpu_count()}


#: Colours of the exit codes in the figures (red is kept for broken contracts).
_CODE_COLOURS = {"0": "tab:blue", "2": "tab:orange", "3": "tab:purple", "130": "tab:cyan",
                 str(-signal.SIGKILL): "tab:grey", "1": "tab:red"}


def write_figures(outcomes: Sequence[Outcome], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in KINDS if any(o.kind == k for o in outcomes)]
    codes = sorted({str(o.returncode) for o in outcomes}, key=lambda c: int(c))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    bottom = [0] * len(kinds)
    for code in codes:
        counts = [sum(o.kind == k and str(o.returncode) == code for o in outcomes)
                  for k in kinds]
        name = "killed (SIGKILL)" if code == str(-signal.SIGKILL) else f"exit {code}"
        axes[0].bar(kinds, counts, bottom=bottom, label=name,
                    color=_CODE_COLOURS.get(code, "black"))
        bottom = [b + c for b, c in zip(bottom, counts, strict=True)]
    axes[0].set_ylabel("cases")
    axes[0].set_title("exit codes per kind of input")
    axes[0].legend(fontsize=8)
    kept = [sum(o.kind == k and not o.problems for o in outcomes) for k in kinds]
    broke = [sum(o.kind == k and bool(o.problems) for o in outcomes) for k in kinds]
    axes[1].bar(kinds, kept, label="contract kept", color="tab:green")
    axes[1].bar(kinds, broke, bottom=kept, label="contract broken", color="tab:red")
    axes[1].set_title(f"{sum(kept)} of {len(outcomes)} cases keep the contract")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    verdicts = out / "fuzz_verdicts.png"
    fig.savefig(verdicts, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    groups = (("exit 2 (bad input)", "2", lambda c: c == 2),
              ("exit 0 / 3 (plan written)", "0", lambda c: c in (0, 3)),
              ("exit 130 (Ctrl-C)", "130", lambda c: c == 130),
              ("killed (SIGKILL)", str(-signal.SIGKILL), lambda c: c is not None and c < 0),
              ("other", "1", lambda c: c not in (0, 2, 3, 130) and not (c is not None and c < 0)))
    for label, code, test in groups:
        sel = [o for o in outcomes if test(o.returncode)]
        if sel:
            ax.scatter([o.seconds for o in sel], [o.peak_mb for o in sel], s=12, label=label,
                       alpha=0.7, color=_CODE_COLOURS[code])
    ax.set_xlabel("wall time of the run, s")
    ax.set_ylabel("peak resident memory, MB")
    ax.set_title("cost of each fuzz case (two at a time on two cores)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    cost = out / "fuzz_cost.png"
    fig.savefig(cost, dpi=110)
    plt.close(fig)
    return [verdicts, cost]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fuzz", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--out", required=True, help="folder for cases.json, summary.json, figures")
    p.add_argument("--cases", type=int, default=400, help="number of cases (default: 400)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generator (default: 0)")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (default: 2)")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds per run (default: 120)")
    p.add_argument("--memory-mb", type=int, default=3072,
                   help="address-space limit of each run, MiB (default: 3072)")
    p.add_argument("--planner", default="quintic",
                   help="planner of runs that do not choose one (default: quintic)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    memory = args.memory_mb * 2**20
    cases = generate(args.cases, args.seed)
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        outcomes = run_campaign(cases, Path(tmp), jobs=args.jobs, timeout=args.timeout,
                                memory_bytes=memory, planner=args.planner)
    (out / "cases.json").write_text(json.dumps(
        [dict(asdict(o), verdict=o.verdict) for o in outcomes], indent=1) + "\n")
    summary = summarise(outcomes, memory)
    summary.update(seed=args.seed, timeout_s=args.timeout)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    figures = write_figures(outcomes, out)
    print(f"{summary['kept']} of {summary['cases']} cases keep the contract; "
          f"{', '.join(str(f) for f in figures)}")
    for o in outcomes:
        if o.problems:
            print(f"  {o.kind}: {o.mutation[:60]}: {o.problems[0][:160]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
