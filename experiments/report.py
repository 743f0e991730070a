"""Benchmark report (REPORT.md + OTB plots) from the result cache; runs no tracker.

    python experiments/report.py [--cache results/bench] [--sequences VALIDATION|ALL|TRAIN|NAME...]
        [--protocols ope tre sre] [--trackers NAME...] [--external DIR]
        [--attributes ../shared/data/otb_attributes.csv] [--attr-sequences VALIDATION|ALL|NAME...]
        [--attr-trackers NAME...] [--data ../shared/data/sequences] [--out reports]
        [--commands "CMD"]... [--note "TEXT"]...

Defaults: every tracker folder of the cache with an ``info.json``; attribute sequences =
every sequence of the attribute file found under ``--data``; attribute trackers = all
trackers (cache and external). ``--commands`` (repeatable) are the commands that filled
the cache; this command is appended to them in the report. Outputs: see ``rdt_jax.report``
(``OUT/REPORT.md``, ``success_<p>.png``, ``precision_<p>.png``, ``attributes_ope.png``).

Errors (missing cache or data, bad attribute / result / info file, unknown tracker) print
one line ``report: error: ...`` and exit with status 2.
"""
from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.common import DEFAULT_DATA, one_line_errors  # noqa: E402
from experiments.configs import splits  # noqa: E402
from rdt_jax import benchmark, datasets, report  # noqa: E402



class ReportError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, like the other errors
        raise ReportError(message)


def resolve_sequences(spec, attributes=None) -> list:
    """VALIDATION | TRAIN | ALL | ATTRIBUTED | names (``configs/splits.resolve``)."""
    return splits.resolve(spec, attributes)


def machine_description() -> str:
    """OS, CPU model and count, Python and the load average (1/5/15 min)."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cpu = f"{os.cpu_count()} CPU cores" + (f" ({model})" if model else "")
    try:
        load = "load average {:.2f} / {:.2f} / {:.2f} (1/5/15 min)".format(*os.getloadavg())
    except OSError:
        load = "load average unavailable"
    return (f"{platform.system()} {platform.release()} {platform.machine()}, {cpu}, "
            f"Python {platform.python_version()}, {load}")


def _load_sequences(data: Path, names) -> dict:
    missing = [n for n in names if not (data / n).is_dir()]
    if missing:
        raise ReportError(f"sequences not found under {data}: {', '.join(missing)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {n: datasets.load_sequence(data / n) for n in names}


def build(a) -> Path:
    out = Path(a.out)
    if out.exists() and not out.is_dir() or any(p.is_file() for p in out.parents):
        raise ReportError(f"--out {a.out} is not a folder (a file is in the way)")
    cache = benchmark.ResultCache(a.cache)
    if not cache.root.is_dir():
        raise ReportError(f"cache folder not found: {cache.root}")
    data = Path(a.data)
    if not data.is_dir():
        raise ReportError(f"data folder not found: {data}")
    have = cache.trackers()
    trackers = a.trackers or [t for t in have if (cache.root / t / "info.json").is_file()]
    unknown = [t for t in trackers if t not in have]
    if unknown:
        raise ReportError(f"trackers not in {cache.root}: {', '.join(unknown)} "
                          f"(have: {', '.join(have) or 'none'})")
    if not trackers and not a.external:
        raise ReportError(f"no tracker folder with info.json in {cache.root} (pass --trackers)")
    attrs = benchmark.load_attributes(a.attributes)
    names = resolve_sequences(a.sequences, a.attributes)
    attr_names = (resolve_sequences(a.attr_sequences, a.attributes) if a.attr_sequences
                  else [s for s in attrs if (data / s).is_dir()])
    seqs = _load_sequences(data, names)
    attr_seqs = _load_sequences(data, attr_names)
    external = (benchmark.read_otb_results(a.external, set(names) | set(attr_names))
                if a.external else {})
    every = trackers + sorted(external)
    # published results always join the attribute plots (make report names its own trackers)
    attr_trackers = list(a.attr_trackers) + [t for t in sorted(external) if t not in a.attr_trackers] \
        if a.attr_trackers else every
    unknown = [t for t in attr_trackers if t not in every]
    if unknown:
        raise ReportError(f"--attr-trackers not among the trackers: {', '.join(unknown)}")

    collected = report.collect(cache, trackers, a.protocols, seqs, external)
    if not collected:
        raise ReportError("no results for the requested sequences: no tracker in the cache and "
                          "no external result file matches them")
    attr_collected = report.collect_attributes(report.collect(
        cache, [t for t in attr_trackers if t in trackers], ["ope"], attr_seqs,
        {t: b for t, b in external.items() if t in attr_trackers}), attrs)
    me = "python experiments/report.py " + " ".join(shlex.quote(x) for x in a.argv)
    return report.write_report(a.out, collected, attr_collected, machine_description(),
                               list(a.commands or []) + [me.strip()], a.note or [])


@one_line_errors
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = _Parser(prog="report", description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--sequences", nargs="+", default=["VALIDATION"],
                    help="VALIDATION | ALL | TRAIN | sequence names")
    ap.add_argument("--protocols", nargs="+", default=list(benchmark.PROTOCOLS),
                    choices=benchmark.PROTOCOLS)
    ap.add_argument("--trackers", nargs="+", default=None,
                    help="cache tracker folders (default: those with info.json)")
    ap.add_argument("--attributes", default=str(ROOT.parent / "shared/data/otb_attributes.csv"))
    ap.add_argument("--attr-sequences", nargs="+", default=None,
                    help="default: every sequence of the attribute file under --data")
    ap.add_argument("--attr-trackers", nargs="+", default=None, help="default: all trackers; published (--external) results are always added")
    ap.add_argument("--external", default=None, help="OTB-format results folder (OPE)")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--out", default=str(ROOT / "reports"))
    ap.add_argument("--commands", action="append", default=None,
                    help="a command that produced the cache (repeatable)")
    ap.add_argument("--note", action="append", default=None, help="a note (repeatable)")
    try:
        a = ap.parse_args(argv)
        a.argv = argv
        path = build(a)
    except (ReportError, benchmark.BenchmarkError, datasets.DatasetError) as e:
        print(f"report: error: {e}", file=sys.stderr)
        return 2
    print(f"report: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
