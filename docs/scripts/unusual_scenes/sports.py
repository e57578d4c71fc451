"""Scene 3: sports field 40 x 20 m, 8 cameras 15-30 m from the field centre, 5-12 m high,
12 players (3 of them in a tight cluster), small in the image.  Variant 'upright': all standing."""
import os, sys, numpy as np
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import SCENES, look_at, procedural, write_scene, yaw_place

variant = sys.argv[1] if len(sys.argv) > 1 else 'running'
F = int(sys.argv[2]) if len(sys.argv) > 2 else 10
rng = np.random.default_rng(3)
cams = []
for i in range(8):
    a = 2 * np.pi * i / 8 + 0.2
    C = (27000 * np.cos(a), 17000 * np.sin(a), rng.uniform(5000, 12000))
    T = (0.4 * C[0] * 0 + rng.normal(0, 2000), rng.normal(0, 1500), 0)
    cams.append(look_at(C, T, 1000, (1920, 1080), name=f'field{i}'))
    print(cams[-1]['name'], 'dist to centre', round(float(np.linalg.norm(cams[-1]['C'])) / 1000, 1), 'm')
# fixed base positions, jittered per frame (a "frame" is a new moment)
base = []
while len(base) < 9:
    p = rng.uniform([-19000, -9000], [19000, 9000])
    if all(np.linalg.norm(p - q) > 2500 for q in base):
        base.append(p)
cl = rng.uniform([-10000, -5000], [10000, 5000])
base += [cl + [0, 0], cl + [700, 300], cl + [200, -800]]
frames = []
for f in range(F):
    people = []
    for i, b in enumerate(base):
        if variant == 'running':
            act = rng.choice(['walking', 'standing', 'arms_raised', 'bending'], p=[0.6, 0.2, 0.1, 0.1])
        else:
            act = 'standing'
        pos = b + (rng.normal(0, 800, 2) if i < 9 else rng.normal(0, 60, 2))
        people.append(yaw_place(procedural(rng, act), rng.uniform(0, 2 * np.pi), pos))
    frames.append(people)
sdir = f'{SCENES}/s3_sports_{variant}'
info = write_scene(sdir, cams, frames, rng, labels=[f'p{i}' for i in range(9)] + ['cluster0', 'cluster1', 'cluster2'],
                   sigma_px=2.5)
print(sdir, info)
