"""Policy training, default setting: finishes within about 60 minutes on 2 CPU cores.

Paper values: Adagrad 1e-4, beta 0.95, replay 5000 + 5000, 40 samples from each memory,
episodes 30-300 frames, K = 50, pool of 4. Two things differ from the paper: the episode
count (and hence wall time) is smaller than its 50,000 (see policy_paper.py), and one
update covers ``batch`` = 8 episodes tracked in lockstep, where the paper updates once per
episode, so the 40 + 40 replayed decisions weigh less beside the batch's own decisions
(``batch=1`` is the paper's once-per-episode update; docs/policy.md).
"""
import ml_collections

from experiments.configs import splits


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.matcher = "ncc"
    c.matcher_weights = ""
    c.seed = 0
    c.init_policy = ""          # a policy weights file to fine-tune from ("" : fresh init)
    c.episodes = 800
    c.batch = 8                 # episodes per update, tracked in lockstep
    c.min_len = 30
    c.max_len = 300
    c.lr = 1e-4                 # Adagrad
    c.beta = 0.95
    c.replay_success = 5000
    c.replay_failure = 5000
    c.replay_samples = 40       # drawn from each memory per update
    c.pool_size = 4
    c.interval = 50
    c.scale_lr = 1.0
    c.scale_penalty = 1.0
    c.scale_from = "chosen"     # TrackerConfig.scale_from: "chosen" (paper), "initial" or "blend"
    c.admit_from = "box"        # TrackerConfig.admit_from: "box" (paper) or "initial"
    c.template_mix = 0.0        # TrackerConfig.template_mix: 0 (paper) .. 1 (initial only)
    c.canvas = (480, 360)       # training frames letterboxed to one size (W, H)
    c.policy_extra = 0          # 0: the paper's policy (map only); 3: + template features (4-7: policy.rich_features)
    c.policy_softmax = False    # False: pi = sigma_i / sum sigma_j (paper); True: softmax of logits
    c.policy_dropout = True     # True: the update's log pi under dropout (keep 0.7; the paper's
                                # regularisation); False: the policy that sampled the actions
    c.policy_peak_gain = 0.0    # > 0: logit += g · max(map), last layer zero (starts as ml)
    c.policy_init_gain = 0.0    # > 0: logit += g · is-initial, last layer zero (starts as single)
    c.reward = "episode"        # "episode": +-1 per episode (paper); "iou": per-frame IoU of every template
    c.iou_steps = 1             # reward="iou": optimiser steps per rollout (its objective is exact per state)
    c.stale_initial = 0         # > 0: each episode's initial template cut up to this many frames before its start
    c.appearance_drift = 0.0    # > 0: the frames' colour and sharpness drift over each episode (train_policy.drift_frames)
    c.drift_kind = "colour"     # appearance_drift > 0: "colour" (drift_frames) or "rotation" (rotate_frames)
    c.reverse_prob = 0.0        # > 0: an update's sequence is played backwards with this probability
    c.flip_prob = 0.0           # > 0: mirrored left-right with this probability (drawn apart from reversal)
    c.iou_replay = 0            # reward="iou": past decisions drawn from each memory per step (0: none)
    c.rollout_mode = "auto"     # reinforce.rollout_mode: "map" on a CPU, "vmap" (lockstep) on an accelerator
    c.devices = 1               # local devices the batch's episodes are split over (0: all; batch must divide)
    c.ckpt_every = 5            # rollouts (= updates unless reward="iou" with iou_steps > 1)
    c.snapshot_every = 10       # rollouts: a policy weights file in WORKDIR/snapshots (0: off)
    c.train_sequences = splits.TRAIN     # validation (splits.VALIDATION): experiments/internal_comparison.py
    return c
