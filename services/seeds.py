"""Every seed rule of a search job, in one place.

A job has one seed (its spec's ``seed``). Everything random in it is derived from that seed in
the open, the way ``mctx`` splits its key, so a job resumed from the database, or run again,
draws exactly what the first run drew:

- selection ``i`` of the job (the i-th leaf it expands, counted over the whole job) draws from
  ``iteration_rng(seed, i)``: its tie-breaks, then the node's own seed (``node_seed``);
- child ``j`` of that node is predicted and scored with ``child_seed(node_seed, j)``;
- the reflection on failed node ``n`` uses ``reflection_seed(seed, n)``;
- inside a model service, backend attempt (or sampling round) ``a`` of one request uses
  ``attempt_seed(request seed, a)``.
"""

from __future__ import annotations

import hashlib
import random

SEED_SPACE = 2**31  # node seeds are 31-bit: every backend takes them


def iteration_rng(seed: int, iteration: int) -> random.Random:
    """The generator of the job's ``iteration``-th selection."""
    return random.Random(f"{seed}:{iteration}")


def node_seed(rng: random.Random) -> int:
    """The seed of the node a selection expands, drawn right after its tie-breaks."""
    return rng.randrange(SEED_SPACE)


def child_seed(seed: int, j: int) -> int:
    """The seed of the ``j``-th child's prediction and score."""
    return (seed + j) % SEED_SPACE


def reflection_seed(seed: int, node_id: int) -> int:
    """The seed of the rollback reflection on the failed node ``node_id``."""
    return seed + node_id


def closing_seed(seed: int, node_id: int) -> int:
    """The seed of the closing-step ``propose`` call on the valuable target ``node_id``."""
    return (seed + 7919 * (node_id + 1)) % SEED_SPACE


def attempt_seed(seed: int | None, attempt: int) -> int | None:
    """The seed of the ``attempt``-th backend call of one request.

    Attempt 0 uses the caller's seed unchanged; later attempts derive a new seed from it so that a
    retry or a new sampling round does not replay the same samples, yet the whole request stays
    reproducible. No seed means the backend samples freely on every attempt.
    """
    if seed is None or attempt == 0:
        return seed
    digest = hashlib.sha256(f"{seed}:{attempt}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF
