import sys, json
import numpy as np
from harness import *
import plans, t2
cfg = t2.cfg2(**json.loads(sys.argv[1])); register(cfg)
dec, pol, th = sys.argv[2], getattr(plans, sys.argv[3]), json.loads(sys.argv[4])
env = make_env(dec, 2)
pos, hp, lab, out = record(env, pol, th, n=int(sys.argv[6]) if len(sys.argv) > 6 else 2)
print("outcome", out)
b = int(np.argmax(out == 2)) if (out == 2).any() else 0
print("episode", b)
print(timeline(env, pos, hp, b, every=int(sys.argv[5]) if len(sys.argv) > 5 else 4))
