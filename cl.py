import sys
sys.path.insert(0, "/tmp/rt")
import adaptive_ctrl.control.gains as G
from rule import run
name, rate = sys.argv[1], float(sys.argv[2])
for spec in sys.argv[3:]:
    kw = eval(f"dict({spec})")
    G.COUPLING_LIMIT = kw.pop("cl", 0.5)
    print(spec, run(name, rate, **kw), flush=True)
