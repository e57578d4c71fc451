"""Scene 1: surgical room. 6 ceiling cameras at 2.8 m, 4x4 m room, patient lying on a table
(top at 0.9 m), 4 staff standing 0.45-0.55 m apart around it; table occludes the staff's legs.
Variant 'upright': same rig and positions, patient standing at the table's place, no table."""
import os, sys, numpy as np
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import SCENES, body_frame, face_towards, look_at, procedural, write_scene

variant = sys.argv[1] if len(sys.argv) > 1 else 'lying'
ncams = int(sys.argv[2]) if len(sys.argv) > 2 else 6
drape = 'drape' in sys.argv          # patient covered from the hips down in every camera
occ = 0.85 if 'heavyocc' in sys.argv else 0.6
F = 20
rng = np.random.default_rng(1)
cams = []
for i, (x, y) in enumerate([(-1900, -1900), (1900, -1900), (1900, 1900), (-1900, 1900), (1950, 0), (-1950, 0)][:ncams]):
    cams.append(look_at((x, y, 2800), (0, 0, 900), 900, (1920, 1080), name=f'or{i}'))
staff_xy = [(-300, 800), (250, 800), (-200, -800), (250, -800)]
frames, labels = [], ['patient', 'staff0', 'staff1', 'staff2', 'staff3']
for f in range(F):
    people = []
    p = procedural(rng, 'standing')
    if variant == 'lying':
        fwd, left, up = body_frame(p[:15])
        B_old = np.stack([fwd, left, up], 1)
        B_new = np.stack([[0, 0, 1.0], [0, -1.0, 0], [1.0, 0, 0]], 1)
        M = B_new @ B_old.T
        q = (p - p[2]) @ M.T
        q += np.array([rng.normal(0, 20), rng.normal(0, 20), 1000.0])
        people.append(q)
    else:
        people.append(face_towards(p, (0, 1000), (0, 0)))
    for (x, y) in staff_xy:
        act = rng.choice(['standing', 'reaching', 'bending'], p=[0.5, 0.3, 0.2])
        s = procedural(rng, act)
        pos = (x + rng.normal(0, 30), y + rng.normal(0, 30))
        people.append(face_towards(s, (pos[0], 0), pos))
    frames.append(people)
boxes = [((-1000, -300, 0), (1000, 300, 880))] if variant == 'lying' else []
sdir = f'{SCENES}/s1_surgical_{variant}' + (f'_{ncams}cam' if ncams != 6 else '') + ('_drape' if drape else '') + ('_heavyocc' if occ > 0.6 else '')
LEGS = np.zeros(19, bool); LEGS[[2, 6, 7, 8, 12, 13, 14]] = True
extra = (lambda ci, pi: LEGS if pi == 0 else np.zeros(19, bool)) if drape else None
info = write_scene(sdir, cams, frames, rng, labels=labels, boxes=[(np.array(a, float), np.array(b, float)) for a, b in boxes],
                   box_exempt=(0,), extra_drop=extra, occ_drop=occ)
print(sdir, info)
