import sys, json
from t1 import *
which = tuple(sys.argv[2].split(",")) if len(sys.argv) > 2 else ("blob", "type", "band_p", "seqA_p", "seqB_p")
n = int(sys.argv[3]) if len(sys.argv) > 3 else 64
for a in json.loads(sys.argv[1]):
    print(a); run(cfg1(**a), n=n, which=which)
