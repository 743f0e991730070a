"""Run trackers through the OTB protocols (OPE, TRE, SRE) with a result cache.

    python experiments/bench.py --ours nanotrack-single nanotrack-rdt ncc-ml \\
        --peers csrt nanotrack --protocols ope tre sre --sequences VALIDATION \\
        [--policy nanotrack=runs/policy-x/policy_nanotrack.npz] [--cache results/bench] [--force]

``--ours`` entries are ``<matcher>-<variant>`` (the shipped weights, and the shipped policy
for ``rdt`` unless ``--policy MATCHER=FILE``); ``--peers`` are OpenCV trackers (see
``experiments/peers.py``; most need opencv-contrib: run this in ``.venv-peers`` for them,
``make report`` does). Every (tracker, protocol, sequence) result is saved as soon as it
is finished under ``CACHE/<tracker>/<protocol>/<sequence>.npz`` with the tracker's
fingerprint (config and weights; OpenCV version for peers): a rerun computes only what is
missing or changed, ``--force`` recomputes, and Ctrl-C keeps every finished result.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from experiments.common import DEFAULT_DATA, heavy_imports, one_line_errors  # noqa: E402
from experiments.configs import splits  # noqa: E402
from rdt_jax import benchmark, datasets, metrics  # noqa: E402
from rdt_jax.errors import InputError  # noqa: E402


ATTRIBUTES_CSV = ROOT.parent / "shared/data/otb_attributes.csv"


def resolve_sequences(spec, attributes=ATTRIBUTES_CSV) -> list[str]:
    """VALIDATION | TRAIN | ALL | ATTRIBUTED | names (``splits.resolve``)."""
    return splits.resolve(spec, attributes)


class Entry:
    """A tracker to benchmark: cache ``name``, legend ``label``, ``key`` and a factory."""

    def __init__(self, name, label, kind, key, make, description="", use_gt=False):
        self.name, self.label, self.kind, self.key = name, label, kind, key
        self.make, self.description, self.use_gt = make, description, use_gt

    def info(self) -> dict:
        return {"name": self.name, "label": self.label, "kind": self.kind, "key": self.key,
                "description": self.description}


def ours_entry(spec: str, policies: dict) -> Entry:
    from rdt_jax.api import Tracker
    matcher, _, variant = spec.partition("-")
    if not variant:
        raise ValueError(f"--ours {spec!r}: expected <matcher>-<variant>, e.g. nanotrack-single")
    pw = policies.get(matcher) if variant == "rdt" else None
    t = Tracker.from_pretrained(matcher=matcher, variant=variant, policy_weights=pw)
    key = t.fingerprint()
    tag = f"-{Path(pw).parent.name}" if pw else ""
    return Entry(f"rdt-{matcher}-{variant}{tag}", f"RDT {matcher} {variant}{tag} (ours)", "ours",
                 key, lambda: Tracker.from_pretrained(matcher=matcher, variant=variant,
                                                      policy_weights=pw),
                 t.description, use_gt=variant == "oracle")


def peer_entry(kind: str) -> Entry:
    import cv2
    from experiments import peers
    ok, why = peers.available(kind)
    if not ok:
        raise RuntimeError(why)
    label = "OpenCV TrackerNano (NanoTrack v2)" if kind == "nanotrack" else f"OpenCV {kind.upper()}"
    return Entry(peers.peer_name(kind), label, "peer", peers.peer_key(),
                 lambda: peers.OpenCVTracker(kind), f"opencv {cv2.__version__} {kind}")


# a run that cannot start, as rdt eval's: loading, a first box outside the image, an
# undecodable frame (FrameError is a RuntimeError), an OpenCV peer's failed init
_RUN_ERRORS = (benchmark.BenchmarkError, datasets.DatasetError, InputError, RuntimeError, cv2.error)


def run(entries, seq_paths, protocols, cache: benchmark.ResultCache, force=False, progress=True,
        failed=None):
    """Benchmark every entry on every sequence and protocol; returns ``{(name, protocol):
    [SeqResult]}`` of what finished (Ctrl-C stops early, keeping it). A sequence that
    cannot be loaded, or a run that cannot start (no valid first box), is reported on one
    line, added to ``failed`` (a list of messages) and skipped; the others go on."""
    from tqdm import tqdm
    out = {}
    failed = [] if failed is None else failed

    def skip(msg):
        failed.append(msg)
        bar.write(f"bench: error: {msg} (skipped)", file=sys.stderr)
    total = len(entries) * len(protocols) * len(seq_paths)
    bar = tqdm(total=total, desc="benchmark", unit="seq", disable=not progress, dynamic_ncols=True)
    try:
        for e in entries:
            d = cache.root / e.name
            d.mkdir(parents=True, exist_ok=True)
            (d / "info.json").write_text(json.dumps(e.info(), indent=2))
            tracker = None
            for p in seq_paths:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", datasets.DatasetWarning)
                        seq = datasets.load_sequence(p)
                except datasets.DatasetError as err:
                    skip(f"{e.name} {Path(p).name}: {err}")
                    bar.update(len(protocols))
                    continue
                for proto in protocols:
                    bar.set_postfix_str(f"{e.name} {proto} {seq.name}")

                    def make():
                        nonlocal tracker
                        tracker = tracker or e.make()
                        return tracker
                    try:
                        r, cached = benchmark.cached_run(cache, make, seq, proto, e.name, e.key,
                                                         force, e.use_gt)
                    except _RUN_ERRORS as err:   # this run only: a bad first box or frame
                        skip(f"{e.name} {proto} {seq.name}: {err}")
                    else:
                        out.setdefault((e.name, proto), []).append((seq, r))
                    bar.update(1)
    except KeyboardInterrupt:
        bar.close()
        print(f"bench: interrupted; {sum(len(v) for v in out.values())} of {total} results "
              f"are saved in {cache.root}", file=sys.stderr)
        raise
    bar.close()
    return out


def summary_lines(out, protocols) -> list[str]:
    names = list(dict.fromkeys(n for n, _ in out))
    head = "| tracker | " + " | ".join(f"{p.upper()} AUC | {p.upper()} P@20" for p in protocols) + " | fps |"
    lines = [head, "|---" * (2 * len(protocols) + 2) + "|"]
    for n in names:
        cells, fps = [], float("nan")
        for p in protocols:
            res = out.get((n, p), [])
            if not res:
                cells += ["—", "—"]
                continue
            agg = metrics.aggregate([r.score(s) for s, r in res])
            cells += [f"{agg['auc']:.3f}", f"{agg['precision20']:.3f}"]
            if p == "ope" or np.isnan(fps):
                fps = benchmark.fps_of(r for _, r in res)
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {fps:.1f} |")
    return lines


@one_line_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ours", nargs="*", default=[], help="<matcher>-<variant> entries")
    ap.add_argument("--peers", nargs="*", default=[], help="OpenCV trackers: csrt kcf mil mosse "
                    "medianflow tld nanotrack")
    ap.add_argument("--protocols", nargs="+", default=["ope"])
    ap.add_argument("--sequences", nargs="+", default=["VALIDATION"],
                    help="VALIDATION | TRAIN | ALL | ATTRIBUTED | names")
    ap.add_argument("--attributes", default=str(ATTRIBUTES_CSV), help="for ATTRIBUTED")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--cache", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--policy", action="append", default=[], help="MATCHER=policy.npz")
    ap.add_argument("--force", action="store_true", help="recompute cached results")
    a = ap.parse_args(argv)
    try:
        protocols = [benchmark.check_protocol(p) for p in a.protocols]
        names = resolve_sequences(a.sequences, a.attributes)
        paths = [Path(a.data) / s for s in names]
        missing = [str(p) for p in paths if not p.is_dir()]
        if missing:
            raise ValueError(f"missing sequences: {', '.join(missing)}")
        policies = {}
        for kv in a.policy:
            m, _, f = kv.partition("=")
            if not f or not Path(f).is_file():
                raise ValueError(f"--policy {kv!r}: expected MATCHER=FILE of an existing file")
            policies[m] = f
        if a.ours:
            with heavy_imports():           # a Ctrl-C while JAX is imported: exit 130
                from rdt_jax import api  # noqa: F401
        entries = [ours_entry(s, policies) for s in a.ours] + [peer_entry(k) for k in a.peers]
        if not entries:
            raise ValueError("nothing to run: give --ours and/or --peers")
    except (ValueError, RuntimeError, OSError) as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return 2
    failed = []
    try:
        out = run(entries, paths, protocols, benchmark.ResultCache(a.cache), a.force, failed=failed)
    except KeyboardInterrupt:
        return 130
    except (benchmark.BenchmarkError, datasets.DatasetError) as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(out, protocols)))
    if failed:
        print(f"bench: {len(failed)} run(s) skipped (errors above)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
