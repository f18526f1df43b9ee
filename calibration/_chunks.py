"""Passes over the samples in chunks (bounded memory) on worker threads.

A pass cuts the samples into the same chunks whatever the thread count and
adds the chunks' partial sums in chunk order, so every total is the same
bit for bit on one thread or four.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CHUNK", "default_workers", "map_chunks", "sum_chunks", "sum_segments"]

#: Samples per chunk of a pass of the positions model: cache-sized pieces
#: and enough of them to keep two or more threads busy to the end.
CHUNK = 4096


def default_workers():
    """Threads for the passes over the samples: the cores this process may
    use, at most 4 (numpy releases the GIL inside the chunk's array
    operations; BLAS stays at one thread per worker)."""
    from imuarray.fusion._threads import available_cores

    return available_cores(4)


def map_chunks(fn, n, chunk, workers=None):
    """``(rows, fn(rows))`` for the chunks ``rows`` of ``range(n)``, in
    order, computed on ``workers`` threads (default
    :func:`default_workers`; 1: in this thread). The caller adds the
    partial results in the order given, so sums do not depend on the
    number of threads."""
    starts = range(0, n, chunk)
    slices = [slice(a, min(a + chunk, n)) for a in starts]
    workers = default_workers() if workers is None else int(workers)
    if workers <= 1 or len(slices) <= 1:
        for rows in slices:
            yield rows, fn(rows)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(workers, len(slices))) as pool:
        yield from zip(slices, pool.map(fn, slices))


def sum_chunks(parts, scores=None):
    """Add up the partial sums of a pass's chunks, in the order given (so
    the totals do not depend on the thread count): arrays and tuples of
    arrays summed, dicts of arrays (per mask pattern) summed per key, the
    reduced scores ``red`` = (segments, sums) added into ``scores``, the
    kept solves ``Y`` listed. Returns (totals, Ys)."""
    tot, Ys = {}, []
    for _, part in parts:
        for name, val in part.items():
            if name == "Y":
                Ys.append(val)
            elif name == "red":
                if scores is not None:
                    scores[val[0]] += val[1]
            elif isinstance(val, dict):
                d = tot.setdefault(name, {})
                for p, a in val.items():
                    d[p] = d[p] + a if p in d else a
            elif isinstance(val, tuple):
                tot[name] = tuple(t + a for t, a in zip(tot[name], val)) if name in tot else val
            else:
                tot[name] = tot[name] + val if name in tot else val
    return tot, Ys


def sum_segments(segment, red):
    """Rows of ``red`` summed per segment: (segments (m,), sums (m, P)),
    the segments distinct, so ``scores[segments] += sums`` adds them."""
    if segment.size > 1 and np.all(segment[1:] > segment[:-1]):
        return segment, red
    if segment.size > 1 and np.all(segment[1:] >= segment[:-1]):  # runs (time segments)
        starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
        return segment[starts], np.add.reduceat(red, starts, axis=0)
    ids, inverse = np.unique(segment, return_inverse=True)
    sums = np.zeros((ids.size,) + red.shape[1:])
    np.add.at(sums, inverse.reshape(-1), red)
    return ids, sums
