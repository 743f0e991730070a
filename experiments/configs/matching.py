"""Training the matching network: ``python experiments/train_matching.py --config=...``.

Every field can be overridden on the command line, e.g.
``--config=experiments/configs/matching.py --config.matcher=ycnn --config.num_steps=20000``.

The train/validation split of ``../shared/data/sequences`` is BY SEQUENCE and written
into the config (``train_sequences`` / ``val_sequences``, from ``configs/splits.py``, the
split every trainer uses): no frame of a validation sequence is ever used for training
(pairs, stills or random patches). The 8 validation sequences mix easy and hard cases
(Crossing, the demo clip, is one, so the demo shows unseen video).
"""
import os
from pathlib import Path

import ml_collections

try:
    from experiments.configs import splits
except ImportError:  # loaded by file path (absl config_flags)
    import importlib.util
    _spec = importlib.util.spec_from_file_location("splits", Path(__file__).with_name("splits.py"))
    splits = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(splits)

REPO = Path(__file__).resolve().parents[2]
DATA = os.environ.get("RDT_SHARED_DATA")
DATA_ROOT = str(Path(DATA) / "sequences") if DATA else str(REPO.parent / "shared" / "data" / "sequences")

# The project's one split (shared with the policy trainer), copied into every config.
VAL_SEQUENCES = list(splits.VALIDATION)
TRAIN_SEQUENCES = list(splits.TRAIN)


# presets: ``--config=experiments/configs/matching.py:<preset>`` -> (matcher, kwargs)
PRESETS = {"xcorr_nano_dw": ("xcorr_nano", {"head_kind": "dw"}),
           "xcorr_nano_dwq": ("xcorr_nano", {"head_kind": "dw", "quality": True}),
           "xcorr_nano_dwqr": ("xcorr_nano", {"head_kind": "dw", "quality": True,
                                              "ref_quality": True})}


def get_config(matcher: str = "xcorr") -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    matcher, kwargs = PRESETS.get(matcher, (matcher, {}))
    c.matcher = matcher                  # xcorr | ycnn | xcorr_nano (or a preset name above)
    c.matcher_kwargs = ml_collections.ConfigDict(kwargs)   # constructor overrides (defaults ship)
    c.workdir = ""                       # default: runs/matching-<matcher>
    c.seed = 0

    # data: the split is by sequence
    c.data_root = DATA_ROOT
    c.train_sequences = tuple(TRAIN_SEQUENCES)     # tuples: overridable from the command line
    c.val_sequences = tuple(VAL_SEQUENCES)
    c.synthetic_sequences = 24           # generated sequences added to training
    c.synthetic_frames = 60
    c.val_synthetic_sequences = 0
    c.still_every = 5                    # every 5th training frame is also a still image
    c.extra_stills = True                # + matplotlib's sample photograph(s)
    c.max_frames_per_sequence = 0        # 0: all
    c.cache_dir = str(REPO / "runs" / "cache")   # decoded regions, reused across runs
    c.max_region = 256                   # cached region side cap (pixels)
    c.data_threads = 1                   # pair-making threads (2 cores are shared)
    c.prefetch = 6                       # batches made ahead

    c.pairs = ml_collections.ConfigDict(dict(
        sigma=1.5, max_gap=100, scale_jitter=1.25, shift_jitter=0.9, center_prob=0.3,
        p_sequence=0.6, p_still=0.4, p_negative=0.05, p_misalign=0.0, misalign_shift=0.5,
        misalign_scale=1.25, misalign_gap=0, scale_power=0.0, with_ref=False, p_ref_self=0.25,
        colour_jitter=0.25, p_gray=0.1, p_flip=0.5, p_blur=0.2, p_erase=0.3, p_distractor=0.3,
        rotate_deg=15.0, warp_scale=1.15, shear=0.1))

    # fine-tuning: start from a weights file's groups (when the run has no checkpoint yet)
    # and train only some groups (comma-separated top-level keys, e.g. "quality"; "": all)
    c.init_from = ""
    c.trainable = ""

    # optimisation (SPEC.md: Adam 1e-4, batch 64; dropout keep 0.8 is the matchers' default)
    c.batch_size = 64
    c.devices = 1                        # local devices each batch is split over (0: all)
    c.learning_rate = 1e-4
    c.num_steps = 100_000                # runs are usually bounded by max_minutes
    c.max_minutes = 0.0                  # stop (and checkpoint) after this many minutes

    # bookkeeping
    c.log_every = 25
    c.ckpt_every = 250
    c.keep_checkpoints = 3
    c.val_every = 500                    # held-out pairs: peak error
    c.val_batches = 4
    c.track_every = 2000                 # tracking AUC on the validation sequences
    c.track_at_end = True
    c.track_max_frames = 0               # 0: whole sequences
    c.track_baseline = True              # NCC on the same sequences, once per run dir
    # TrackerConfig overrides for validation tracking; ``track_use`` picks (comma-separated)
    c.track_settings = ml_collections.ConfigDict({
        "paper": {"scale_lr": 1.0, "scale_penalty": 1.0},     # highest peak wins, full jump
        "damped": {"scale_lr": 0.5, "scale_penalty": 0.97},   # SiamFC-style damping
    })
    c.track_use = "paper,damped"
    return c
