"""The loop of :meth:`imuarray.fusion.online.OnlineCalibrator.run`: a whole
recording in time order, static poses gathered pose by pose, the kept
estimates and their σ recorded at a decimation."""

from __future__ import annotations

import logging

import numpy as np

from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.online_results import OnlineResult

__all__ = ["run_online", "add_pose"]

log = logging.getLogger("imuarray.fusion.online")


def run_online(f, log_, *, decimate=62, cov_every=10, progress=False, excitation_std=1e-4):
    """Filter ``log_`` with the :class:`~imuarray.fusion.online.OnlineCalibrator`
    ``f`` (advanced in place); arguments and result as
    :meth:`~imuarray.fusion.online.OnlineCalibrator.run`."""

    decimate, cov_every = int(decimate), int(cov_every)
    if decimate < 1 or cov_every < 1:
        raise ValueError("decimate and cov_every must be >= 1")
    K = f.n_accel
    t_all = np.asarray(log_.time, float)
    A = np.asarray(log_.accel, float)
    Gy = np.asarray(log_.gyro, float)
    av = np.asarray(log_.accel_valid, bool)
    gv = np.asarray(log_.gyro_valid, bool)
    pose = getattr(log_, "pose", None)
    pose = np.full(t_all.size, -1) if pose is None else np.asarray(pose)
    rec = {k: [] for k in ("t", "m", "r", "sd", "sh", "nis", "dof")}
    sd = np.zeros((K, 3))
    sh = np.zeros((K, 3))
    bar = None
    if progress:
        import sys

        from tqdm import tqdm
        bar = tqdm(total=t_all.size, file=sys.stderr, unit="sample", desc="filter")
    n_poses = 0
    kept = 0
    if not f.noise_levels_known and not (pose >= 0).any():
        raise ValueError("the log has no static poses to take the noise levels from: pass "
                         "accel_std= and gyro_std= (m/s², rad/s per sample), or label the "
                         "static poses (datasets.segment_static)")
    n_waiting = 0
    t_used = None  # the last used sample's time
    with one_blas_thread():
        i = 0
        n = t_all.size
        while i < n:
            p = pose[i]
            if p >= 0:
                j = i
                while j < n and pose[j] == p:
                    j += 1
                add_pose(f, A[i:j], Gy[i:j], av[i:j], gv[i:j])
                n_poses += 1
                if bar is not None:
                    bar.update(j - i)
                i = j
                continue
            if not f.noise_levels_known and n_poses == 0:
                n_waiting += 1  # no noise level before the first static pose
                i += 1
                continue
            res = f.update(A[i], Gy[i], time=t_all[i], accel_valid=av[i],
                              gyro_valid=gv[i])
            if res.used:
                t_used = t_all[i]
                if (f.n_used - 1) % decimate == 0:
                    if kept % cov_every == 0:
                        sd = f.position_std()
                        sh = f.excitation_std() <= excitation_std
                    kept += 1
                    rec["t"].append(t_all[i])
                    rec["m"].append(res.motion)
                    rec["r"].append(f.positions)
                    rec["sd"].append(sd)
                    rec["sh"].append(sh)
                    rec["nis"].append(res.nis)
                    rec["dof"].append(res.dof)
            if bar is not None:
                bar.update(1)
            i += 1
        # a recording shorter than the acquisition: decided at its end, and
        # the replayed state is what its last sample reports
        res = f.settle_timing()
        if res is not None and res.used and t_used is not None:
            if not (rec["t"] and rec["t"][-1] == t_used):
                for v in rec.values():
                    v.append(None)
                rec["t"][-1] = t_used
            for k, v in (("m", res.motion), ("r", f.positions), ("sd", f.position_std()),
                         ("sh", f.excitation_std() <= excitation_std), ("nis", res.nis),
                         ("dof", res.dof)):
                rec[k][-1] = v
    if bar is not None:
        bar.close()
    if n_waiting:
        log.info("%d moving samples before the first static pose left out (no noise "
                 "level yet)", n_waiting)
    sd_all = np.reshape(rec["sd"], (-1, K, 3))
    mot = np.reshape(rec["m"], (-1, 9))
    final_cov = f.position_cov if f.n_used else np.full((K - 1, 3, K - 1, 3), np.nan)
    unexc = f.not_excited(excitation_std) if f.n_used else []
    if unexc:
        log.warning("the motion has not excited %s: the readings alone leave them a σ "
                    "above %.3g mm (their estimate is still the prior's); record rotations "
                    "about all three axes", ", ".join(unexc), 1e3 * excitation_std)
    return OnlineResult(
        time=np.asarray(rec["t"], float), specific_force=mot[:, 0:3], omega=mot[:, 3:6],
        domega=mot[:, 6:9], positions=np.reshape(rec["r"], (-1, K, 3)),
        position_std=sd_all, nis=np.asarray(rec["nis"], float),
        dof=np.asarray(rec["dof"], int), excited=np.reshape(rec["sh"], (-1, K, 3)),
        n_samples=int(t_all.size), n_used=int(f.n_used), n_static_poses=n_poses,
        downweighted_share=f.downweighted_share, nothing_share=f.nothing_share,
        mean_nis_dof=f.mean_nis_dof,
        final_positions=f.positions, final_position_cov=final_cov,
        misfit_scale=float(f.misfit_scale))


def add_pose(f, accel, gyro, accel_valid, gyro_valid):
    """Give ``f`` one static pose from its samples: means, counts, scatter.

    Parameters
    ----------
    f : OnlineCalibrator
    accel : ndarray, shape (m, K, 3) — m/s²
    gyro : ndarray, shape (m, G, 3) — rad/s
    accel_valid, gyro_valid : ndarray of bool, shapes (m, K), (m, G)
    """
    va = accel_valid[..., None]
    na = accel_valid.sum(axis=0)
    ma = np.where(va, accel, 0.0).sum(axis=0) / np.maximum(na, 1)[:, None]
    sa = (np.where(va, accel - ma[None], 0.0) ** 2).sum(axis=(0, 2))
    vg = gyro_valid[..., None]
    ng = gyro_valid.sum(axis=0)
    mg = np.where(vg, gyro, 0.0).sum(axis=0) / np.maximum(ng, 1)[:, None]
    sg = (np.where(vg, gyro - mg[None], 0.0) ** 2).sum(axis=(0, 2))
    f.update_static(ma, na, mg, ng, accel_scatter=sa, gyro_scatter=sg)
