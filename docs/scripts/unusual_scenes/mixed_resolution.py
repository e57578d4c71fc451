"""Scene 5: studio, 6 cameras on a ring (r = 4.5 m, h 2.2 m) of very different resolutions:
2x 3840x2160, 2x 640x480, 1x 1920x1080, 1x 1280x960 wide-angle with strong barrel distortion
(k1 = -0.25, k2 = 0.06, given in the calibration; ~190 px at the corners).  4 people walking/standing.
Variant 'uniform': the same people, every camera 1920x1080, f = 1400, no distortion."""
import os, sys, numpy as np
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import SCENES, look_at, procedural, write_scene, yaw_place

variant = sys.argv[1] if len(sys.argv) > 1 else 'mixed'
F = 20
rng = np.random.default_rng(5)
spec = [((3840, 2160), 3000, None), ((640, 480), 520, None), ((3840, 2160), 3000, None),
        ((640, 480), 520, None), ((1920, 1080), 1400, None), ((1280, 960), 560, [-0.25, 0.06, 0.0, 0.0, 0.0])]
cams = []
for i, (size, f, dist) in enumerate(spec):
    if variant != 'mixed':
        size, f, dist = (1920, 1080), 1400, None
    a = 2 * np.pi * i / 6 + 0.1
    r = 4500 if dist is None else 2600     # the wide camera sits closer, people reach its corners
    C = (r * np.cos(a), r * np.sin(a), 2200)
    cams.append(look_at(C, (0, 0, 900), f, size, dist=dist, name=f'mix{i}'))
spots = [(-900, -600), (800, -700), (-200, 900), (900, 800)]
frames = []
for fr in range(F):
    people = []
    for s in spots:
        act = rng.choice(['walking', 'standing', 'reaching'], p=[0.5, 0.3, 0.2])
        people.append(yaw_place(procedural(rng, act), rng.uniform(0, 2 * np.pi), np.array(s) + rng.normal(0, 150, 2)))
    frames.append(people)
sdir = f'{SCENES}/s5_mixedres_{variant}'
info = write_scene(sdir, cams, frames, rng, labels=['a', 'b', 'c', 'd'])
print(sdir, info)
