"""Regenerate the repository's recorded results, and the README numbers taken from them.

The records are listed in ``records.toml`` at the repository root (one ``[[record]]`` entry each: name, command,
outputs, approximate minutes, optional ``needs``). Usage, from the repository root::

    python tools/regenerate.py --list                 # the records, their run times and outputs
    python tools/regenerate.py --only bench sweep     # regenerate some (in the order given)
    python tools/regenerate.py                        # regenerate every record (hours on a 2-core machine)
    python tools/regenerate.py --dry-run              # print what would run
    python tools/regenerate.py --readme               # refill README and docs/ text between <!-- record: ... --> markers
    python tools/regenerate.py --check-readme         # exit 1 if the README or a docs/ page differs from the records

After a command succeeds, every output is stamped with where it came from: a ``.json`` output whose top level is an
object gets a ``"provenance"`` key, a ``.md`` output an HTML comment as its last line (replaced on the next run),
and ``records/NAME.json`` lists the command, code version (``git describe --always --dirty``), machine
(:func:`skinoptics.experiments.bench.machine_info`), start time, run time and each output file's sha256.

README markers
--------------
In ``README.md`` and in every Markdown page under ``docs/`` (:func:`marked_pages`):
``<!-- record: PATH#POINTER | FORMAT -->TEXT<!-- /record -->``. PATH is a ``.json`` or ``.csv`` file of the
repository (a CSV reads as a list of row objects), POINTER a JSON pointer (RFC 6901: ``/key/0/key``, ``~1`` for a
``/`` inside a key) whose segments may also select a list element by fields, ``[field=value,field=value]`` (a ``/``
may stand inside the brackets), where a value ``@/pointer`` is read from the same file. FORMAT is a Python format string over ``v`` (the value) and
``pct`` (100·v), e.g. ``{v:.2f}`` or ``{pct:.1f} %``; without it floats print with 3 significant digits.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import hashlib
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "records.toml"
README = REPO / "README.md"
DOCS = REPO / "docs"
PROVENANCE_DIR = REPO / "records"
MD_STAMP = re.compile(r"\n?<!-- provenance: .*? -->\n?\Z", re.S)
MARKER = re.compile(r"<!-- record: (?P<ref>[^|>]+?)(?:\s*\|\s*(?P<fmt>.*?))?\s*-->(?P<text>.*?)<!-- /record -->", re.S)
FIELDS = {"name": str, "command": str, "outputs": list, "minutes": (int, float), "needs": list, "notes": str}
REQUIRED = ("name", "command", "outputs", "minutes")


class RecordError(ValueError):
    """A malformed records.toml entry, README marker or record reference (the message names file, key and value)."""


# ---------------------------------------------------------------------------------------------------- records.toml
def load_records(path: Path = RECORDS) -> list[dict]:
    """The ``[[record]]`` entries of ``path``, checked: required keys present, types right, names unique."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise RecordError(f"{path}: {exc}") from exc
    records = data.get("record", [])
    if not isinstance(records, list) or not records:
        raise RecordError(f"{path}: no [[record]] entries")
    seen = set()
    for i, rec in enumerate(records):
        where = f"{path.name}: record {i + 1} ({rec.get('name', '?')})"
        for key in REQUIRED:
            if key not in rec:
                raise RecordError(f"{where}: missing key {key!r} (required: {', '.join(REQUIRED)})")
        for key, value in rec.items():
            if key not in FIELDS:
                raise RecordError(f"{where}: unknown key {key!r} (allowed: {', '.join(FIELDS)})")
            if not isinstance(value, FIELDS[key]):
                raise RecordError(f"{where}: {key} = {value!r} is not of type {FIELDS[key]}")
        if not re.fullmatch(r"[a-z0-9][a-z0-9-]*", rec["name"]):
            raise RecordError(f"{where}: name {rec['name']!r} must be lower-case letters, digits and '-'")
        if rec["name"] in seen:
            raise RecordError(f"{where}: duplicate name {rec['name']!r}")
        if not rec["outputs"] or not all(isinstance(o, str) for o in rec["outputs"]):
            raise RecordError(f"{where}: outputs must be a non-empty list of paths, got {rec['outputs']!r}")
        if rec["minutes"] <= 0:
            raise RecordError(f"{where}: minutes = {rec['minutes']!r} must be > 0")
        seen.add(rec["name"])
    return records


def missing_needs(rec: dict, root: Path = REPO) -> list[str]:
    return [n for n in rec.get("needs", []) if not (root / n).exists()]


# ---------------------------------------------------------------------------------------------------- provenance
def code_version(root: Path = REPO) -> str:
    try:
        return subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict:
    try:
        from skinoptics.experiments.bench import machine_info
    except ImportError:  # the package is not importable from here: record what the standard library sees
        import platform

        return dict(
            cpu=platform.processor() or "unknown", logical_cores=os.cpu_count(), python=platform.python_version()
        )
    info = machine_info(threads=int(os.environ.get("OMP_NUM_THREADS", "0") or 0))
    info.pop("date_utc", None)
    return info


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _output_files(rec: dict, root: Path) -> list[Path]:
    files = []
    for out in rec["outputs"]:
        p = root / out
        if p.is_dir():
            files += sorted(q for q in p.rglob("*") if q.is_file() and not q.name.startswith("."))
        elif p.is_file():
            files.append(p)
    return files


def stamp(rec: dict, prov: dict, root: Path = REPO) -> list[Path]:
    """Write ``prov`` into the record's .json/.md outputs and ``records/NAME.json``; returns the output files."""
    line = (
        f"<!-- provenance: regenerated by `{prov['command']}` (python tools/regenerate.py --only {rec['name']}), "
        f"code {prov['code_version']}, {prov['machine'].get('cpu', '?')}, {prov['finished_utc']} UTC -->"
    )
    files = _output_files(rec, root)
    for f in files:
        if f.suffix == ".json":
            try:
                data = json.loads(f.read_text())
            except (ValueError, UnicodeDecodeError):
                continue
            if isinstance(data, dict):
                data["provenance"] = prov
                _write_atomic(f, json.dumps(data, indent=1) + "\n")
        elif f.suffix == ".md":
            text = MD_STAMP.sub("", f.read_text()).rstrip("\n")
            _write_atomic(f, f"{text}\n\n{line}\n")
    listing = dict(
        prov,
        name=rec["name"],
        outputs={f.relative_to(root).as_posix(): hashlib.sha256(f.read_bytes()).hexdigest() for f in files},
    )
    (root / PROVENANCE_DIR.name).mkdir(exist_ok=True)
    _write_atomic(root / PROVENANCE_DIR.name / f"{rec['name']}.json", json.dumps(listing, indent=1) + "\n")
    return files


def regenerate(rec: dict, root: Path = REPO, dry_run: bool = False) -> int:
    missing = missing_needs(rec, root)
    if missing:
        print(f"[{rec['name']}] skipped: needs {', '.join(missing)}")
        return 0
    print(f"[{rec['name']}] {rec['command']}   (about {rec['minutes']:g} min)", flush=True)
    if dry_run:
        return 0
    started = datetime.datetime.now(datetime.timezone.utc)
    t0 = time.perf_counter()
    r = subprocess.run(rec["command"], shell=True, cwd=root)
    seconds = time.perf_counter() - t0
    if r.returncode != 0:
        print(
            f"[{rec['name']}] FAILED (exit {r.returncode}) after {seconds:.0f} s; outputs not stamped", file=sys.stderr
        )
        return r.returncode
    prov = dict(
        command=rec["command"],
        code_version=code_version(root),
        machine=machine(),
        started_utc=started.strftime("%Y-%m-%d %H:%M:%S"),
        finished_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
        seconds=round(seconds, 1),
    )
    files = stamp(rec, prov, root)
    absent = [o for o in rec["outputs"] if not (root / o).exists()]
    if absent:
        print(f"[{rec['name']}] FAILED: the command did not write {', '.join(absent)}", file=sys.stderr)
        return 1
    print(f"[{rec['name']}] done in {seconds:.0f} s: {len(files)} files stamped ({prov['code_version']})")
    return 0


# ---------------------------------------------------------------------------------------------------- README markers
def _load_doc(path: Path):
    if path.suffix == ".json":
        return json.loads(path.read_text())
    if path.suffix == ".csv":
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    raise RecordError(f"{path}: only .json and .csv records can be referenced")


def _segments(pointer: str) -> list[str]:
    """Split a pointer (without its leading '/') on '/', except inside ``[...]`` selectors."""
    out, cur, depth = [], "", 0
    for ch in pointer:
        if ch == "/" and depth == 0:
            out.append(cur)
            cur = ""
            continue
        depth += (ch == "[") - (ch == "]")
        cur += ch
    return out + [cur]


def _unescape(seg: str) -> str:
    return seg.replace("~1", "/").replace("~0", "~")


def resolve(doc, pointer: str, where: str):
    """The value at JSON pointer ``pointer`` in ``doc``, with ``[field=value,...]`` list selectors."""
    if pointer in ("", "/"):
        return doc
    if not pointer.startswith("/"):
        raise RecordError(f"{where}: pointer {pointer!r} must start with '/'")
    cur = doc
    for raw in _segments(pointer[1:]):
        seg = raw if raw.startswith("[") else _unescape(raw)
        if seg.startswith("[") and seg.endswith("]"):
            if not isinstance(cur, list):
                raise RecordError(f"{where}: selector {seg} applied to a {type(cur).__name__}, not a list")
            conds = []
            for cond in seg[1:-1].split(","):
                field, sep, value = cond.partition("=")
                if not sep:
                    raise RecordError(f"{where}: selector {seg}: expected field=value, got {cond!r}")
                value = resolve(doc, value[1:], where) if value.startswith("@") else _unescape(value)
                conds.append((field.strip(), str(value)))
            hits = [x for x in cur if isinstance(x, dict) and all(str(x.get(f)) == v for f, v in conds)]
            if not hits:
                raise RecordError(f"{where}: no element matches {seg}")
            cur = hits[0]
        elif isinstance(cur, list):
            try:
                cur = cur[int(seg)]
            except (ValueError, IndexError) as exc:
                raise RecordError(f"{where}: index {seg!r} not in a list of {len(cur)}") from exc
        elif isinstance(cur, dict):
            if seg not in cur:
                raise RecordError(f"{where}: key {seg!r} not found (keys: {', '.join(map(str, list(cur)[:12]))})")
            cur = cur[seg]
        else:
            raise RecordError(f"{where}: cannot index a {type(cur).__name__} with {seg!r}")
    return cur


def format_value(value, fmt: str | None, where: str) -> str:
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            return value if not fmt else fmt.format(v=value, pct=value)
    if fmt:
        try:
            return fmt.format(v=value, pct=100 * value if isinstance(value, (int, float)) else value)
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise RecordError(f"{where}: format {fmt!r} failed on {value!r}: {exc}") from exc
    if isinstance(value, float):
        return f"{value:.3g}" if math.isfinite(value) else str(value)
    return str(value)


def readme_values(text: str, root: Path = REPO, name: str = "README.md") -> list[tuple[str, str, str]]:
    """(marker reference, text in the README, text from the records) for every marker in ``text``."""
    out, docs = [], {}
    for m in MARKER.finditer(text):
        ref = m.group("ref").strip()
        line = text.count("\n", 0, m.start()) + 1
        where = f"{name}:{line}: record {ref!r}"
        path, sep, pointer = ref.partition("#")
        if not sep:
            raise RecordError(f"{where}: expected PATH#POINTER")
        f = root / path.strip()
        if not f.is_file():
            raise RecordError(f"{where}: {path} does not exist")
        if f not in docs:
            docs[f] = _load_doc(f)
        value = resolve(docs[f], pointer.strip(), where)
        out.append((ref, m.group("text"), format_value(value, m.group("fmt"), where)))
    return out


def marked_pages(root: Path = REPO) -> list[Path]:
    """The Markdown files whose record markers are checked: ``README.md`` and every page under ``docs/`` (not the
    Sphinx build)."""
    docs = sorted(p for p in (root / "docs").rglob("*.md") if "_build" not in p.relative_to(root).parts)
    return [root / "README.md", *docs]


def fill_readme(text: str, root: Path = REPO, name: str = "README.md") -> str:
    """``text`` with every marker's text replaced by the value its record gives."""
    values = iter(readme_values(text, root, name))

    def sub(m):
        ref, _, new = next(values)
        fmt = m.group("fmt")
        return f"<!-- record: {ref}{' | ' + fmt if fmt else ''} -->{new}<!-- /record -->"

    return MARKER.sub(sub, text)


# ---------------------------------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the records and exit")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="regenerate only these records")
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    ap.add_argument("--readme", action="store_true", help="refill the README numbers from the records")
    ap.add_argument("--check-readme", action="store_true", help="exit 1 if README numbers differ from the records")
    args = ap.parse_args(argv)
    try:
        records = load_records()
        if args.list:
            width = max(len(r["name"]) for r in records)
            for r in records:
                missing = missing_needs(r)
                note = f"   [needs {', '.join(missing)}]" if missing else ""
                print(
                    f"{r['name']:<{width}}  ~{r['minutes']:>4g} min  {r['command']}{note}\n"
                    f"{'':<{width}}  -> {', '.join(r['outputs'])}"
                )
            print(f"{len(records)} records, about {sum(r['minutes'] for r in records):g} min in all")
            return 0
        if args.readme or args.check_readme:
            n_bad = 0
            for page in marked_pages():
                name = page.relative_to(REPO).as_posix()
                text = page.read_text()
                values = readme_values(text, name=name)
                if not values:
                    continue
                if args.check_readme:
                    bad = [(ref, old, new) for ref, old, new in values if old != new]
                    for ref, old, new in bad:
                        print(f"{name}: {ref}: the page says {old!r}, the record gives {new!r}")
                    print(f"{name}: {len(values) - len(bad)} numbers match their records, {len(bad)} differ")
                    n_bad += len(bad)
                    continue
                new = fill_readme(text, name=name)
                if new != text:
                    _write_atomic(page, new)
                print(f"{name}: {len(values)} marked numbers filled from the records")
            return 1 if n_bad else 0
        by_name = {r["name"]: r for r in records}
        chosen = records
        if args.only:
            unknown = [n for n in args.only if n not in by_name]
            if unknown:
                raise RecordError(f"--only: unknown record(s) {', '.join(unknown)} (known: {', '.join(by_name)})")
            chosen = [by_name[n] for n in args.only]
        failed = [r["name"] for r in chosen if regenerate(r, dry_run=args.dry_run) != 0]
    except RecordError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
