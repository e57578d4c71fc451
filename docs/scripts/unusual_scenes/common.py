"""Shared helpers for the audit scenes: cameras, poses, projection, detector noise, files, metrics.

Everything here is plain numpy; the only library call is the documented procedural
pose sampler dispose.data.synthetic.poses.sample_poses (docs/synthetic.md).
World: mm, z up.  Cameras: x_cam = R X + t, OpenCV axes.
"""
import json, os, subprocess, time
# the scenes' folders go below $SCENES (default ./unusual_scenes)
SCENES = os.environ.get('SCENES', 'unusual_scenes')
import numpy as np
from scipy.optimize import linear_sum_assignment

from dispose.data.synthetic.poses import sample_poses

P15 = ['neck', 'nose', 'mid_hip', 'l_sh', 'l_el', 'l_wr', 'l_hip', 'l_kn', 'l_an',
       'r_sh', 'r_el', 'r_wr', 'r_hip', 'r_kn', 'r_an']
# COCO-17 index -> source in our 19-joint layout (P15 + l_eye r_eye l_ear r_ear = 15..18)
COCO_FROM19 = [1, 15, 16, 17, 18, 3, 9, 4, 10, 5, 11, 6, 12, 7, 13, 8, 14]

METHODS = ['dispose', 'mvpose', 'compose', 'dispose-stage1']


# ---------------------------------------------------------------- cameras
def look_at(C, target, f, size, dist=None, name='cam'):
    C = np.asarray(C, float); target = np.asarray(target, float)
    fwd = target - C; fwd /= np.linalg.norm(fwd)
    up = np.array([0, 0, 1.0])
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0, 0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    t = -R @ C
    W, H = size
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    d = np.zeros(8) if dist is None else np.r_[np.asarray(dist, float), np.zeros(8 - len(dist))]
    return dict(name=name, K=K, R=R, t=t, dist=d, size=(int(W), int(H)), C=C)


def write_calibration(path, cams):
    out = {"format": "dispose.cameras", "version": 1, "units": "mm",
           "convention": "x_cam = R X_world + t; OpenCV axes; dist = k1 k2 p1 p2 k3 k4 k5 k6; image_size = W H",
           "cameras": [{"name": c['name'], "K": c['K'].tolist(), "R": c['R'].tolist(),
                        "t": c['t'].tolist(), "dist": c['dist'].tolist(),
                        "image_size": list(c['size'])} for c in cams]}
    with open(path, 'w') as fh:
        json.dump(out, fh, indent=1)


def project(cam, X):
    """X (..., 3) world mm -> (..., 2) px with distortion, depth (...)."""
    Xc = X @ cam['R'].T + cam['t']
    z = Xc[..., 2]
    zs = np.where(np.abs(z) < 1e-6, 1e-6, z)
    x = Xc[..., 0] / zs; y = Xc[..., 1] / zs
    k1, k2, p1, p2, k3, k4, k5, k6 = cam['dist']
    r2 = x * x + y * y
    rad = (1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3) / (1 + k4 * r2 + k5 * r2 ** 2 + k6 * r2 ** 3)
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = cam['K']
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return np.stack([u, v], -1), z


# ---------------------------------------------------------------- poses
def body_frame(p):
    up = p[0] - p[2]; up /= np.linalg.norm(up)
    left = p[3] - p[9]; left -= up * np.dot(left, up); left /= np.linalg.norm(left)
    fwd = np.cross(left, up)
    return fwd, left, up


def add_face(p15):
    """(15,3) -> (19,3): eyes and ears placed rigidly around the nose."""
    fwd, left, up = body_frame(p15)
    nose = p15[1]
    le = nose + 30 * up + 32 * left - 15 * fwd
    re = nose + 30 * up - 32 * left - 15 * fwd
    la = nose + 20 * up + 75 * left - 95 * fwd
    ra = nose + 20 * up - 75 * left - 95 * fwd
    return np.concatenate([p15, np.stack([le, re, la, ra])], 0)


def gt15(p19):
    """Ground truth as dispose can see it from COCO keypoints: neck = mean of the shoulders,
    mid_hip = mean of the hips (dispose's own COCO->Panoptic-15 conversion)."""
    g = p19[:15].copy()
    g[0] = (p19[3] + p19[9]) / 2
    g[2] = (p19[6] + p19[12]) / 2
    return g


def procedural(rng, activity):
    """One Panoptic-15 pose from the library's sampler, root at xy = 0, then with face (19,3)."""
    p = sample_poses(rng, 1, activity, area_mm=(1.0, 1.0))[0]
    p = p.copy()
    p[:, :2] -= p[2, :2]
    return add_face(p)


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_axis(axis, a):
    axis = np.asarray(axis, float); axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def face_towards(p19, xy_target, xy_pos):
    """Yaw the pose about its root so that it faces xy_target when standing at xy_pos; move it there."""
    fwd, _, _ = body_frame(p19[:15])
    cur = np.arctan2(fwd[1], fwd[0])
    d = np.asarray(xy_target, float) - np.asarray(xy_pos, float)
    want = np.arctan2(d[1], d[0])
    root = p19[2].copy(); root[2] = 0
    q = (p19 - root) @ rot_z(want - cur).T
    q[:, 0] += xy_pos[0]; q[:, 1] += xy_pos[1]
    return q


def yaw_place(p19, yaw, xy):
    root = p19[2].copy(); root[2] = 0
    q = (p19 - root) @ rot_z(yaw).T
    q[:, 0] += xy[0]; q[:, 1] += xy[1]
    return q


# ---------------------------------------------------------------- detector model
def segment_hits_box(C, P, lo, hi):
    """Does the segment C->P pass through the axis-aligned box [lo, hi]?  (slab method)"""
    d = P - C
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-9:
            if C[k] < lo[k] or C[k] > hi[k]:
                return False
        else:
            a = (lo[k] - C[k]) / d[k]; b = (hi[k] - C[k]) / d[k]
            a, b = min(a, b), max(a, b)
            t0, t1 = max(t0, a), min(t1, b)
            if t0 > t1:
                return False
    return t1 > 0 and t0 < 0.999


def synth_detections(cams, people, rng, *, sigma_px=1.5, sigma_rel=0.008, miss=0.05,
                     occ_drop=0.6, fp_rate=0.3, outlier=0.02, boxes=(), box_exempt=(), extra_drop=None,
                     min_joints=5):
    """people: list of (19,3).  Returns per camera a list of (17,3) COCO keypoints (x, y, score),
    and per camera the list of GT ids (-1 = false positive)."""
    out, ids = [], []
    for ci, cam in enumerate(cams):
        W, H = cam['size']
        projs = [project(cam, p) for p in people]
        depth = [np.median(z) for _, z in projs]
        bboxes = []
        for (uv, z) in projs:
            ok = z > 0
            if ok.sum() < 2:
                bboxes.append(None); continue
            lo = uv[ok].min(0); hi = uv[ok].max(0); c = (lo + hi) / 2; h = (hi - lo) / 2 * 0.8
            bboxes.append((c - h, c + h))
        dets, did = [], []
        for pi, (uv, z) in enumerate(projs):
            vis = z > 100
            vis &= (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
            score = np.clip(rng.uniform(0.6, 0.95) + rng.normal(0, 0.08, 19), 0.05, 1.0)
            # occlusion by nearer people
            for qi in range(len(people)):
                if qi == pi or bboxes[qi] is None or depth[qi] >= depth[pi]:
                    continue
                lo, hi = bboxes[qi]
                inside = (uv[:, 0] > lo[0]) & (uv[:, 0] < hi[0]) & (uv[:, 1] > lo[1]) & (uv[:, 1] < hi[1])
                drop = inside & (rng.random(19) < occ_drop)
                vis &= ~drop
                score = np.where(inside & ~drop, score * 0.5, score)
            # occlusion by boxes (tables)
            if pi not in box_exempt:
                for (blo, bhi) in boxes:
                    for j in range(19):
                        if vis[j] and segment_hits_box(cam['C'], people[pi][j], blo, bhi):
                            vis[j] = False
            if extra_drop is not None:
                vis &= ~extra_drop(ci, pi)
            vis &= rng.random(19) >= miss
            size = max(np.ptp(uv[vis], 0).max() if vis.sum() > 1 else 0, 1.0)
            sig = sigma_px + sigma_rel * size
            uvn = uv + rng.normal(0, sig, uv.shape)
            out_j = rng.random(19) < outlier
            ang = rng.uniform(0, 2 * np.pi, 19)
            shift = rng.uniform(0.1, 0.4, 19) * size
            uvn[out_j] += (np.stack([np.cos(ang), np.sin(ang)], -1) * shift[:, None])[out_j]
            kp = np.zeros((17, 3))
            for k, src in enumerate(COCO_FROM19):
                if vis[src]:
                    kp[k] = [uvn[src, 0], uvn[src, 1], score[src]]
            if (kp[:, 2] > 0).sum() >= min_joints:
                dets.append(kp); did.append(pi)
        # false positives: a random 2D skeleton somewhere in the image
        for _ in range(rng.poisson(fp_rate)):
            p = procedural(rng, 'standing')
            h = rng.uniform(0.1, 0.4) * H
            xy = np.stack([p[:, 0] - p[2, 0], -(p[:, 2] - p[:, 2].min())], -1)
            xy = xy / np.ptp(p[:, 2]) * h
            xy += [rng.uniform(0.1, 0.9) * W, rng.uniform(0.3, 0.95) * H]
            kp = np.zeros((17, 3))
            sc = rng.uniform(0.15, 0.5)
            for k, src in enumerate(COCO_FROM19):
                if 0 <= xy[src, 0] < W and 0 <= xy[src, 1] < H:
                    kp[k] = [xy[src, 0], xy[src, 1], np.clip(sc + rng.normal(0, 0.05), 0.05, 1)]
            if (kp[:, 2] > 0).sum() >= min_joints:
                dets.append(kp); did.append(-1)
        order = rng.permutation(len(dets))
        out.append([dets[i] for i in order]); ids.append([did[i] for i in order])
    return out, ids


def write_scene(sdir, cams, frames_people, rng, labels=None, **noise):
    """frames_people: list over frames of list of (19,3).  Writes calib.json, dets/<cam>.json, gt.npz."""
    os.makedirs(os.path.join(sdir, 'dets'), exist_ok=True)
    write_calibration(os.path.join(sdir, 'calib.json'), cams)
    per_cam = [[] for _ in cams]
    det_ids = [[] for _ in cams]
    stats = dict(dets=0, fps=0, person_views=0, px_h=[])
    for fi, people in enumerate(frames_people):
        dets, ids = synth_detections(cams, people, rng, **noise)
        for ci in range(len(cams)):
            for kp, i in zip(dets[ci], ids[ci]):
                vis = kp[:, 2] > 0
                per_cam[ci].append({"image_id": fi, "category_id": 1,
                                    "keypoints": [round(float(v), 3) for v in kp.reshape(-1)],
                                    "score": round(float(kp[vis, 2].mean()), 4)})
                det_ids[ci].append(int(i))
                stats['dets'] += 1; stats['fps'] += i < 0
                if i >= 0:
                    stats['person_views'] += 1
                    stats['px_h'].append(np.ptp(kp[vis, 1]))
    for ci, cam in enumerate(cams):
        with open(os.path.join(sdir, 'dets', cam['name'] + '.json'), 'w') as fh:
            json.dump(per_cam[ci], fh)
    with open(os.path.join(sdir, 'det_ids.json'), 'w') as fh:
        json.dump({cam['name']: det_ids[ci] for ci, cam in enumerate(cams)}, fh)
    P = max(len(p) for p in frames_people)
    gt = np.full((len(frames_people), P, 15, 3), np.nan)
    for fi, people in enumerate(frames_people):
        for pi, p in enumerate(people):
            gt[fi, pi] = gt15(p)
    np.savez(os.path.join(sdir, 'gt.npz'), gt=gt,
             labels=np.array(labels if labels is not None else ['person'] * P))
    h = np.array(stats['px_h'])
    info = dict(frames=len(frames_people), people_per_frame=float(np.mean([len(p) for p in frames_people])),
                detections=stats['dets'], false_pos=stats['fps'], person_views=stats['person_views'],
                det_height_px_median=float(np.median(h)) if len(h) else 0,
                det_height_px_p10_p90=[float(np.percentile(h, 10)), float(np.percentile(h, 90))] if len(h) else [])
    with open(os.path.join(sdir, 'scene_info.json'), 'w') as fh:
        json.dump(info, fh, indent=1)
    return info


# ---------------------------------------------------------------- running and metrics
def run_predict(sdir, method, timeout=900):
    out = os.path.join(sdir, 'out', method + '.json')
    os.makedirs(os.path.dirname(out), exist_ok=True)
    cmd = ['dispose', 'predict', '--calibration', os.path.join(sdir, 'calib.json'),
           '--detections', os.path.join(sdir, 'dets'), '--out', out, '--method', method, '--no-resume']
    t = time.time()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                           env={**os.environ, 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'})
        rc, so, se = r.returncode, r.stdout, r.stderr
    except subprocess.TimeoutExpired as e:
        rc, so, se = 'timeout', e.stdout or '', e.stderr or ''
        so = so.decode() if isinstance(so, bytes) else so
        se = se.decode() if isinstance(se, bytes) else se
    dt = time.time() - t
    with open(os.path.join(sdir, 'out', method + '.log'), 'w') as fh:
        fh.write(' '.join(cmd) + f'\n# rc={rc} time={dt:.1f}s\n--- stdout\n{so}\n--- stderr\n{se}\n')
    return rc, dt, out


def load_pred(path):
    d = json.load(open(path))
    frames = {}
    for fr in d['frames']:
        ps = []
        for person in fr['people']:
            j = np.array([[np.nan] * 3 if v is None else v for v in person['joints']], float)
            comp = person.get('completed')
            c = np.array([[np.nan] * 3 if v is None else v for v in comp], float) if comp else np.full((15, 3), np.nan)
            ps.append((j, c, person.get('detections')))
        frames[fr['frame']] = ps
    return frames, d['cameras']


def evaluate(sdir, method, thresh=500.0):
    g = np.load(os.path.join(sdir, 'gt.npz'))
    gt, labels = g['gt'], list(g['labels'])
    path = os.path.join(sdir, 'out', method + '.json')
    if not os.path.exists(path):
        return None
    pred, camnames = load_pred(path)
    idp = os.path.join(sdir, 'det_ids.json')
    det_ids = json.load(open(idp)) if os.path.exists(idp) else None
    wrong_dets = tot_dets = 0
    F = gt.shape[0]
    n_true = n_pred = n_match = 0
    errs_tri, errs_all, per_label, null_joints, joint_err = [], [], {}, 0, np.zeros(15)
    joint_cnt = np.zeros(15)
    for fi in range(F):
        gts = [p for p in gt[fi] if not np.isnan(p).all()]
        gidx = [i for i in range(gt.shape[1]) if not np.isnan(gt[fi, i]).all()]
        ps = pred.get(fi, [])
        n_true += len(gts); n_pred += len(ps)
        if not ps or not gts:
            for i in gidx:
                per_label.setdefault(labels[i], []).append(np.nan)
            continue
        est = [np.where(np.isnan(j), c, j) for j, c, _ in ps]
        cost = np.zeros((len(ps), len(gts)))
        for a, e in enumerate(est):
            for b, gg in enumerate(gts):
                d = np.linalg.norm(e - gg, axis=1)
                cost[a, b] = np.nanmean(d) if np.isfinite(d).any() else 1e9
        ra, rb = linear_sum_assignment(cost)
        matched_g = set()
        for a, b in zip(ra, rb):
            if cost[a, b] < thresh:
                n_match += 1; matched_g.add(b)
                d_tri = np.linalg.norm(ps[a][0] - gts[b], axis=1)
                d_all = np.linalg.norm(est[a] - gts[b], axis=1)
                errs_tri.extend(d_tri[np.isfinite(d_tri)]); errs_all.extend(d_all[np.isfinite(d_all)])
                null_joints += int((~np.isfinite(d_all)).sum())
                fin = np.isfinite(d_all)
                joint_err[fin] += d_all[fin]; joint_cnt[fin] += 1
                per_label.setdefault(labels[gidx[b]], []).append(float(np.nanmean(d_all)))
                if det_ids is not None and ps[a][2] is not None:
                    for cn, di in zip(camnames, ps[a][2]):
                        if di is not None:
                            tot_dets += 1
                            wrong_dets += det_ids[cn][di] != gidx[b]
        for b in range(len(gts)):
            if b not in matched_g:
                per_label.setdefault(labels[gidx[b]], []).append(np.nan)
    res = dict(method=method, frames=F, true=n_true, pred=n_pred, matched=n_match,
               missed=n_true - n_match, ghosts=n_pred - n_match,
               mpjpe_tri=float(np.mean(errs_tri)) if errs_tri else float('nan'),
               mpjpe_all=float(np.mean(errs_all)) if errs_all else float('nan'),
               null_joints=null_joints, wrong_dets=wrong_dets, used_dets=tot_dets,
               per_joint={P15[j]: round(float(joint_err[j] / joint_cnt[j]), 1) if joint_cnt[j] else None for j in range(15)},
               per_label={k: dict(found=int(np.sum(np.isfinite(v))), of=len(v),
                                  mpjpe=round(float(np.nanmean(v)), 1) if np.isfinite(v).any() else None)
                          for k, v in per_label.items()})
    return res


def warnings_of(sdir, method):
    p = os.path.join(sdir, 'out', method + '.log')
    if not os.path.exists(p):
        return []
    txt = open(p).read()
    se = txt.split('--- stderr\n', 1)[-1]
    lines = [l for l in se.splitlines() if ('arn' in l or 'rror' in l or 'Traceback' in l)]
    return lines


def run_all(sdir, methods=METHODS, timeout=900):
    results = []
    for m in methods:
        rc, dt, _ = run_predict(sdir, m, timeout=timeout)
        r = evaluate(sdir, m) if rc == 0 else None
        if r is None:
            r = dict(method=m, error=f'rc={rc}')
        r['rc'] = rc; r['time_s'] = round(dt, 1)
        r['warnings'] = warnings_of(sdir, m)
        results.append(r)
        print(f"{os.path.basename(sdir):28s} {m:15s} rc={rc} {dt:6.1f}s  "
              + (f"true={r['true']} pred={r['pred']} match={r['matched']} missed={r['missed']} "
                 f"ghosts={r['ghosts']} mpjpe_tri={r['mpjpe_tri']:.1f} mpjpe_all={r['mpjpe_all']:.1f} null={r['null_joints']} wrongdet={r['wrong_dets']}/{r['used_dets']}"
                 if 'true' in r else r.get('error', '')), flush=True)
        for lab, v in r.get('per_label', {}).items():
            print(f"      {lab}: {v}")
        for w in r['warnings'][:8]:
            print('      W:', w[:300])
    with open(os.path.join(sdir, 'results.json'), 'w') as fh:
        json.dump(results, fh, indent=1, default=str)
    return results
