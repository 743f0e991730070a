"""Benchmark report: OTB tables and plots from a ``benchmark.ResultCache``.

Scoring is ``benchmark`` / ``metrics`` (nothing is recomputed here differently): each
cached result is scored with ``SeqResult.score`` (OTB pooling of a protocol's runs), the
sequences are averaged with ``metrics.aggregate`` and the attributes with
``benchmark.attribute_scores``.

Completeness rule: an entry (tracker x protocol, or tracker x attribute) is *complete*
when every sequence of its set has a usable result. Only complete entries are averaged in
the tables and drawn in the plots; a partial one reads ``incomplete k/n`` in the tables
and is left out of the plots (never an average over a silently smaller set); one without
any result reads ``—``.

``write_report(out_dir, ...)`` writes into ``out_dir``:

- ``REPORT.md``: title, date, machine, the commands (code block), a tracker list, the
  OPE/TRE/SRE table (AUC and P@20 per protocol, OPE fps), the figures, a per-attribute
  OPE AUC table, a per-sequence OPE AUC table and the notes;
- ``success_<protocol>.png`` and ``precision_<protocol>.png`` for every protocol with at
  least one complete tracker (OTB-paper style: one line per tracker, legend
  ``label [AUC]`` / ``label [P@20]`` sorted by that score);
- ``attributes_ope.png``: a 2 x 4 grid of success plots, one per ``benchmark.ATTRIBUTES``.

Matplotlib renders through the Agg canvas directly (no pyplot, no global state).
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from rdt_jax import benchmark, metrics

__all__ = ["Entry", "tracker_info", "collect", "collect_attributes", "line_styles",
           "plot_success", "plot_precision", "plot_attributes", "write_report"]

DASH = "—"
KINDS = ("ours", "peer", "external")


# ----------------------------------------------------------------------------- collecting
@dataclass(frozen=True)
class Entry:
    """One tracker on one protocol (or one attribute's sequences).

    Attributes:
      tracker: cache folder name (or external tracker name).
      protocol: ``ope``, ``tre`` or ``sre``.
      label: legend label (``info.json`` ``label``, else the tracker name).
      kind: ``ours``, ``peer``, ``external`` (or ``unknown`` without ``info.json``).
      sequences: every sequence of the set, in order.
      scores: ``{sequence: metrics.SeqScore}`` for the sequences with a usable result.
      missing: ``{sequence: reason}`` for the others (``not computed``, or why the
        cached result does not fit the sequence).
      curves: ``metrics.aggregate`` over ``scores`` (only meaningful when ``complete``).
      fps: ``benchmark.fps_of`` over the results (NaN without timing, e.g. external).
    """

    tracker: str
    protocol: str
    label: str
    kind: str
    sequences: Tuple[str, ...]
    scores: Dict[str, metrics.SeqScore]
    missing: Dict[str, str]
    curves: dict
    fps: float = float("nan")
    description: str = ""

    @property
    def n_done(self) -> int:
        return len(self.scores)

    @property
    def n_total(self) -> int:
        return len(self.sequences)

    @property
    def complete(self) -> bool:
        return self.n_total > 0 and not self.missing

    @property
    def run(self) -> bool:
        """At least one sequence has a result."""
        return self.n_done > 0

    @property
    def status(self) -> str:
        """``complete``, ``not run`` or ``incomplete k/n``."""
        if self.complete:
            return "complete"
        return f"incomplete {self.n_done}/{self.n_total}" if self.run else "not run"

    @property
    def auc(self) -> float:
        return float(self.curves["auc"]) if self.complete else float("nan")

    @property
    def precision20(self) -> float:
        return float(self.curves["precision20"]) if self.complete else float("nan")


def tracker_info(cache: benchmark.ResultCache, tracker: str) -> dict:
    """``ROOT/<tracker>/info.json`` with defaults (``name`` = ``label`` = tracker, ``kind``
    ``unknown``, empty ``description``). A file that is not a JSON object raises
    ``benchmark.BenchmarkError``. Without a key there, the fingerprint of an ``rdt eval``
    summary in the folder (``summary.json``, else TRE's, else SRE's) is the key, so that
    results another tracker left there read as stale instead of joining its row."""
    info = {"name": tracker, "label": tracker, "kind": "unknown", "description": "", "key": ""}
    p = cache.path(tracker, "ope", "_").parents[1] / "info.json"   # ROOT/<tracker>/info.json
    if p.is_file():
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise benchmark.BenchmarkError(f"{p}: not valid JSON ({e})") from None
        if not isinstance(data, dict):
            raise benchmark.BenchmarkError(f"{p}: must hold a JSON object")
        info.update({k: str(v) for k, v in data.items() if k in info and v is not None})
    if not info["key"]:         # an `rdt eval` folder: its summary names the tracker
        for f in ("summary.json", "summary_tre.json", "summary_sre.json"):
            try:
                data = json.loads((p.parent / f).read_text())
            except (OSError, ValueError):
                continue
            if isinstance(data, dict) and data.get("fingerprint"):
                info["key"] = str(data["fingerprint"])
                if not p.is_file():
                    info.update(kind="ours", description=f"rdt eval: matcher {data.get('matcher')}, "
                                f"variant {data.get('variant')} ({f})")
                break
    return info


def _misfit(result: benchmark.SeqResult, seq) -> Optional[str]:
    """Why a cached result cannot be scored against ``seq`` (None when it can)."""
    n = len(np.asarray(seq.gt).reshape(-1, 4))
    if not result.runs or len(result.boxes) != len(result.runs):
        return f"{len(result.boxes)} box arrays for {len(result.runs)} runs"
    for run, boxes in zip(result.runs, result.boxes):
        if len(boxes) != n - run.start:
            return f"run {run.label}: {len(boxes)} boxes for {n - run.start} frames"
    return None


def _aggregate(scores: Mapping[str, metrics.SeqScore]) -> dict:
    with warnings.catch_warnings():       # an empty set gives NaN curves, on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        return metrics.aggregate(dict(scores))


def _entry(tracker: str, protocol: str, info: dict, seqs: Mapping[str, object],
           results: Mapping[str, Optional[benchmark.SeqResult]]) -> Entry:
    scores, missing, used = {}, {}, []
    for name, seq in seqs.items():
        r = results.get(name)
        why = "not computed" if r is None else r if isinstance(r, str) else _misfit(r, seq)
        if why:
            missing[name] = why
            continue
        scores[name] = r.score(seq)
        used.append(r)
    return Entry(tracker, protocol, info["label"], info["kind"], tuple(seqs), scores, missing,
                 _aggregate(scores), benchmark.fps_of(used), info.get("description", ""))


STALE = "stale: made by another version of the tracker or on other frames (make bench reruns it)"
UNREADABLE = "unreadable cache file (make bench recomputes it)"


def _cached(cache: benchmark.ResultCache, tracker: str, protocol: str, seq, key: str, digests):
    """The cached result of ``tracker`` made with ``key`` (its ``info.json``'s; any when
    empty) on this very sequence (``digests``: its ``benchmark.sequence_digest`` and the
    earlier one), or why there is none: None when absent, ``STALE`` when another key or
    other frames made it, ``UNREADABLE`` for a file that is not a result."""
    r = cache.load(tracker, protocol, seq.name, key or None, *digests)
    if r is None and cache.path(tracker, protocol, seq.name).is_file():
        return STALE if cache.load(tracker, protocol, seq.name) is not None else UNREADABLE
    return r


def _as_mapping(seqs) -> Dict[str, object]:
    return dict(seqs) if isinstance(seqs, Mapping) else {s.name: s for s in seqs}


def collect(cache: benchmark.ResultCache, trackers: Iterable[str], protocols: Iterable[str],
            seqs, external: Optional[Mapping[str, Mapping[str, np.ndarray]]] = None
            ) -> Dict[str, Dict[str, Entry]]:
    """Score every cached result -> ``{tracker: {protocol: Entry}}``.

    Args:
      cache: the result cache; results are loaded with the key the tracker's ``info.json``
        records (any, without one) and for the sequence's frames; another one reads stale.
      trackers: cache tracker names (folders), in any order.
      protocols: subset of ``benchmark.PROTOCOLS``.
      seqs: ``{name: sequence}`` or an iterable of sequences (``.name``, ``.gt``,
        ``.valid``, ``.size``): the evaluation set.
      external: ``{tracker: {sequence: (N, 4) boxes}}`` (``benchmark.read_otb_results``):
        published OPE results, added with kind ``external``; their other protocols are
        ``not run``. A name that is also a cache tracker raises ``BenchmarkError``.
    """
    seqs = _as_mapping(seqs)
    protocols = [benchmark.check_protocol(p) for p in protocols]
    trackers = list(trackers)
    out: Dict[str, Dict[str, Entry]] = {}
    digests = {s: (benchmark.sequence_digest(seq), benchmark.sequence_digest(seq, 1))
               for s, seq in seqs.items()}          # once per sequence: it reads every file's size
    for t in trackers:
        info = tracker_info(cache, t)
        out[t] = {p: _entry(t, p, info, seqs, {s: _cached(cache, t, p, seq, info["key"], digests[s])
                                                 for s, seq in seqs.items()})
                  for p in protocols}
    for t, boxes in (external or {}).items():
        if t in out:
            raise benchmark.BenchmarkError(f"external tracker {t!r} is also a cache tracker")
        info = {"label": t, "kind": "external",
                "description": "published results (OTB format), OPE only, no timing"}
        ope = {s: benchmark.external_result(t, s, b) for s, b in boxes.items() if s in seqs}
        out[t] = {p: _entry(t, p, info, seqs, ope if p == "ope" else {}) for p in protocols}
    return out


def collect_attributes(collected: Mapping[str, Mapping[str, Entry]],
                       attrs: Mapping[str, set], protocol: str = "ope") -> Dict[str, dict]:
    """Per attribute of ``benchmark.ATTRIBUTES``: ``{"name", "sequences" (the set's
    sequences with it), "evaluated" (the whole set), "entries": {tracker: Entry}}``, each
    entry restricted to the attribute's sequences (curves from
    ``benchmark.attribute_scores``; complete only when the tracker has all of them)."""
    evaluated = next(iter(collected.values()))[protocol].sequences if collected else ()
    out = {}
    for a, name in benchmark.ATTRIBUTES.items():
        per = {}
        for t, by_protocol in collected.items():
            e = by_protocol[protocol]
            names = tuple(s for s in e.sequences if a in attrs.get(s, set()))
            curves = benchmark.attribute_scores(e.scores, attrs, [a])[a]
            per[t] = Entry(t, protocol, e.label, e.kind, names,
                           {s: e.scores[s] for s in curves["sequences"]},
                           {s: e.missing[s] for s in names if s in e.missing}, curves,
                           description=e.description)
        out[a] = {"name": name, "evaluated": list(evaluated), "entries": per,
                  "sequences": [s for s in evaluated if a in attrs.get(s, set())]}
    return out


# ----------------------------------------------------------------------------- plotting
_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
            "#17becf", "#bcbd22", "#7f7f7f", "#000000")       # 11 and 4 dashes: 44 pairs
_DASHES = ("-", "--", "-.", ":")


def line_styles(kinds: Mapping[str, str]) -> Dict[str, dict]:
    """``{tracker: kind}`` -> ``{tracker: matplotlib line kwargs}``: a distinct
    (colour, dash) pair per tracker (44 before one repeats), ours first (red, solid)
    and thicker."""
    order = sorted(kinds, key=lambda t: (kinds[t] != "ours", t.lower()))
    return {t: {"color": _COLOURS[i % len(_COLOURS)], "linestyle": _DASHES[i % len(_DASHES)],
                "linewidth": 2.8 if kinds[t] == "ours" else 1.6}
            for i, t in enumerate(order)}


def _styles_for(entries: Sequence[Entry], styles: Optional[Mapping[str, dict]]) -> Mapping[str, dict]:
    return styles if styles is not None else line_styles({e.tracker: e.kind for e in entries})


def _figure(figsize):
    """A matplotlib ``Figure`` on an Agg canvas, constrained layout (legends included)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_SECOND = {"auc": "precision20", "precision20": "auc"}   # tie-break of the legend order


def _ranked(entries: Iterable[Entry], score: str) -> List[Entry]:
    """The complete entries, best ``score`` first."""
    return sorted((e for e in entries if e.complete),
                  key=lambda e: (-getattr(e, score), -getattr(e, _SECOND[score]), e.label.lower()))


def _legend_rows(n: int, ncol: int) -> int:
    return -(-n // ncol)


def _curve_axes(ax, entries: Sequence[Entry], styles: Mapping[str, dict], curve: str,
                score: str, x: np.ndarray, fontsize: float, ncol: int,
                handlelength: float = 3.2) -> List[str]:
    """Draw the complete entries on ``ax`` with a legend ``label [score]`` (best first,
    read down the columns) below the axes, so that it never hides a curve; returns the
    trackers drawn, in legend order."""
    drawn = _ranked(entries, score)
    for e in drawn:
        ax.plot(x, e.curves[curve], label=f"{e.label} [{getattr(e, score):.3f}]",
                clip_on=False, zorder=3, **styles[e.tracker])   # visible along y = 1 too
    ax.set_xlim(x[0], x[-1])
    ax.set_ylim(0, 1)
    ax.grid(True, linestyle=":", linewidth=0.6, color="0.7")
    if drawn:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=ncol,
                  fontsize=fontsize, frameon=False, handlelength=handlelength,
                  columnspacing=handlelength / 3,
                  borderaxespad=0.0)
    return [e.tracker for e in drawn]


def _single_plot(entries, path, title, styles, curve, score, x, xlabel, ylabel) -> List[str]:
    entries = list(entries)
    rows = _legend_rows(sum(e.complete for e in entries), 2)
    fig = _figure((6.0, 4.5 + 0.17 * rows))
    ax = fig.subplots()
    drawn = _curve_axes(ax, entries, _styles_for(entries, styles), curve, score, x, 8.0, 2)
    ax.set_title(title, fontsize=12)
    ax.set_xlabel(xlabel, fontsize=11)
    ax.set_ylabel(ylabel, fontsize=11)
    ax.tick_params(labelsize=9)
    fig.savefig(path, dpi=130, bbox_inches="tight", pad_inches=0.1)
    return drawn


def plot_success(entries: Iterable[Entry], path, title: str,
                 styles: Optional[Mapping[str, dict]] = None) -> List[str]:
    """OTB success plot (success rate vs overlap threshold 0..1) of the complete entries,
    legend ``label [AUC]`` sorted by AUC; writes a PNG to ``path``, returns the trackers
    drawn in legend order. ``styles``: ``line_styles`` output (default: from entries)."""
    return _single_plot(entries, path, title, styles, "success_curve", "auc",
                        metrics.IOU_THRESHOLDS, "Overlap threshold", "Success rate")


def plot_precision(entries: Iterable[Entry], path, title: str,
                   styles: Optional[Mapping[str, dict]] = None) -> List[str]:
    """OTB precision plot (precision vs location error threshold 0..50 px) of the
    complete entries, legend ``label [P@20]`` sorted by P@20; like ``plot_success``."""
    return _single_plot(entries, path, title, styles, "precision_curve", "precision20",
                        metrics.CE_THRESHOLDS, "Location error threshold (px)", "Precision")


def plot_attributes(per_attr: Mapping[str, dict], path,
                    styles: Optional[Mapping[str, dict]] = None) -> Dict[str, List[str]]:
    """2 x 4 grid of success plots, one per attribute (``collect_attributes`` output),
    titled ``name (n sequences)``, each with its legend ``label [AUC]`` (complete entries
    only, small font, below the plot); an attribute without sequences says so instead.
    Writes a PNG to ``path``; returns ``{attribute: trackers drawn}``."""
    if styles is None:
        styles = line_styles({t: e.kind for a in per_attr.values() for t, e in a["entries"].items()})
    empty = {"sequences": [], "entries": {}}
    rows = max([_legend_rows(sum(e.complete for e in per_attr.get(a, empty)["entries"].values()), 2)
                for a in benchmark.ATTRIBUTES] + [0])
    fig = _figure((16.0, 2 * (3.3 + 0.12 * rows) + 0.5))
    axes = fig.subplots(2, 4).ravel()
    drawn = {}
    for ax, (a, name) in zip(axes, benchmark.ATTRIBUTES.items()):
        d = per_attr.get(a, empty)
        n = len(d["sequences"])
        ax.set_title(f"{name} ({n} sequence{'' if n == 1 else 's'})", fontsize=10)
        ax.set_xlabel("Overlap threshold", fontsize=8, labelpad=1)
        ax.set_ylabel("Success rate", fontsize=8, labelpad=1)
        ax.tick_params(labelsize=7)
        if n == 0:
            ax.text(0.5, 0.5, "no sequence with this attribute", ha="center", va="center",
                    fontsize=9, color="0.4", transform=ax.transAxes)
        drawn[a] = _curve_axes(ax, list(d["entries"].values()) if n else [], styles,
                               "success_curve", "auc", metrics.IOU_THRESHOLDS, 6.0, 2, 2.6)
    fig.suptitle("Success plots of OPE per attribute", fontsize=12)
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.1)
    return drawn


# ----------------------------------------------------------------------------- report
def _md(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _num(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else DASH


def _unusable(e: Entry) -> bool:
    """``e`` has results, none usable (stale, or not fitting the sequence)."""
    return bool(e.missing) and any(why != "not computed" for why in e.missing.values())


def _cell(e: Optional[Entry], score: str) -> str:
    if e is not None and not e.run and _unusable(e):
        return "unusable"
    if e is None or not e.run:
        return DASH
    if not e.complete:
        return f"incomplete {e.n_done}/{e.n_total}"
    return _num(getattr(e, score))


def _fps_cell(e: Optional[Entry]) -> str:
    if e is None or not math.isfinite(e.fps):
        return DASH
    return f"{e.fps:.1f}" + ("" if e.complete else f" ({e.n_done}/{e.n_total} seqs)")


def _table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> List[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _rank(entries: Iterable[Entry]) -> List[Entry]:
    """Complete entries by AUC (best first), then partial ones, then not run."""
    return sorted(entries, key=lambda e: (not e.complete, not e.run,
                                          -e.auc if e.complete else 0.0, e.label.lower()))


def _main_table(collected, protocols) -> List[str]:
    first = protocols[0]
    head = ["tracker", "kind"]
    for p in protocols:
        head += [f"{p.upper()} AUC", f"{p.upper()} P@20"]
    head.append("fps (OPE)")
    rows = []
    for e0 in _rank(by[first] for by in collected.values()):
        by = collected[e0.tracker]
        row = [_md(e0.label), e0.kind]
        for p in protocols:
            row += [_cell(by.get(p), "auc"), _cell(by.get(p), "precision20")]
        rows.append(row + [_fps_cell(by.get("ope"))])
    return _table(head, rows)


def _attr_table(per_attr, order: Sequence[str]) -> List[str]:
    """Rows: the trackers in ``order`` first, then the others by label."""
    head = ["tracker"] + [f"{a} (n={len(per_attr[a]['sequences'])})" for a in benchmark.ATTRIBUTES]
    trackers = {t: e for d in per_attr.values() for t, e in d["entries"].items()}
    rank = {t: i for i, t in enumerate(order)}
    rows = []
    for t in sorted(trackers, key=lambda t: (rank.get(t, len(rank)), trackers[t].label.lower())):
        row = [_md(trackers[t].label)]
        for a in benchmark.ATTRIBUTES:
            e = per_attr[a]["entries"].get(t)
            row.append(DASH if e is None else _cell(e, "auc"))
        rows.append(row)
    return _table(head, rows)


def _sequence_table(collected, protocol="ope") -> List[str]:
    entries = _rank(by[protocol] for by in collected.values() if protocol in by)
    if not entries:
        return []
    head = ["sequence"] + [_md(e.label) for e in entries]
    rows = [[_md(s)] + [_num(e.scores[s].auc) if s in e.scores else DASH for e in entries]
            for s in entries[0].sequences]
    return _table(head, rows)


def _left_out(entries: Iterable[Entry]) -> str:
    out = [f"{e.label} ({e.n_done}/{e.n_total})" for e in entries if e.run and not e.complete]
    return ("Left out of the plots (incomplete): " + ", ".join(out) + ".") if out else ""


def write_report(out_dir, collected: Mapping[str, Mapping[str, Entry]],
                 attrs_collected: Optional[Mapping[str, dict]], machine: str,
                 commands: Sequence[str], notes: Sequence[str] = (),
                 date: Optional[str] = None) -> Path:
    """Write ``out_dir/REPORT.md`` and its PNGs (see the module docstring); returns the
    path of ``REPORT.md``. ``collected``: ``collect`` output; ``attrs_collected``:
    ``collect_attributes`` output (None: no attribute section)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not collected:
        raise ValueError("write_report: no tracker collected")
    protocols = [p for p in benchmark.PROTOCOLS if any(p in by for by in collected.values())]
    kinds = {t: next(iter(by.values())).kind for t, by in collected.items()}
    if attrs_collected:
        kinds.update({t: e.kind for d in attrs_collected.values() for t, e in d["entries"].items()})
    styles = line_styles(kinds)
    ranked = _rank(by[protocols[0]] for by in collected.values())
    seq_names = ranked[0].sequences
    date = date or time.strftime("%Y-%m-%d %H:%M %Z")

    md = ["# Tracking benchmark report", "",
          f"- Date: {date}", f"- Machine: {machine}",
          f"- Sequences ({len(seq_names)}): {', '.join(seq_names)}",
          "- Protocols (OTB toolkit): OPE = one run from frame 0; TRE = 20 runs from later "
          "start frames; SRE = 12 runs with shifted / scaled initial boxes; runs of a "
          "sequence are pooled, sequences weigh the same.", "",
          "## Commands", "", "```sh", *commands, "```", "",
          "## Trackers", ""]
    md += [f"- **{_md(e.label)}** (`{e.tracker}`, {e.kind})"
           + (f": {_md(e.description)}" if e.description else "") for e in ranked]
    md += ["", "## OPE / TRE / SRE", "",
           "AUC = area under the success curve (mean over 21 overlap thresholds), P@20 = "
           "precision at 20 px. `incomplete k/n`: results for only k of the n sequences "
           "(not averaged, not plotted); `unusable`: results that cannot be scored (the "
           "notes say why); `—`: not run.", ""]
    md += _main_table(collected, protocols)
    md += ["", "fps (OPE): tracker updates per second of tracker time over all OPE runs; "
           "image decoding excluded, the first update of each run (initialisation) "
           "excluded; `—` for external results (no timing).", "", "## Plots", ""]
    for p in protocols:
        entries = [by[p] for by in collected.values() if p in by]
        n_ok = sum(e.complete for e in entries)
        if n_ok == 0:
            md += [f"No tracker has complete {p.upper()} results: no {p.upper()} plot.", ""]
            continue
        title = f"{p.upper()} ({len(seq_names)} sequences)"
        plot_success(entries, out / f"success_{p}.png", f"Success plots of {title}", styles)
        plot_precision(entries, out / f"precision_{p}.png", f"Precision plots of {title}", styles)
        md += [f"### {p.upper()}", "", f"![{p.upper()} success](success_{p}.png) "
               f"![{p.upper()} precision](precision_{p}.png)", ""]
        left = _left_out(entries)
        md += [left, ""] if left else []
    if attrs_collected:
        attr_seqs = next(iter(attrs_collected.values()))["evaluated"]
        plot_attributes(attrs_collected, out / "attributes_ope.png", styles)
        md += ["## Attributes (OPE AUC)", "",
               f"Attribute set: the sequences with each attribute among those evaluated for "
               f"attributes ({', '.join(attr_seqs) or 'none'}); n = sequences with the "
               f"attribute. " + "; ".join(f"{a} = {n}" for a, n in benchmark.ATTRIBUTES.items())
               + ".", ""]
        md += _attr_table(attrs_collected, [e.tracker for e in ranked])
        md += ["", "![attributes](attributes_ope.png)", ""]
    if "ope" in protocols:
        md += ["## Per-sequence OPE AUC", ""] + _sequence_table(collected) + [""]
    reasons = [f"{e.label} {e.protocol.upper()} {s}: {why}" for by in collected.values()
               for e in by.values() for s, why in e.missing.items() if why != "not computed"]
    notes = list(notes or []) + (["Results left out: " + "; ".join(reasons)] if reasons else [])
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    path = out / "REPORT.md"
    path.write_text("\n".join(md))
    return path
