import sys

import torch

sys.argv = ["grasp_cem.py", "1", "32", "0", sys.argv[1] if len(sys.argv) > 1 else "training"]
import grasp_cem as cem

mu = torch.load(f"cem_{cem.objects}.pt")["mu"]
for name, w in (("cem", mu), ("policy_mean", cem.pol)):
    fit, err = cem.evaluate(w[None], 777)
    print(name, "holding", float(fit[0]), "err@5kgf", float(err[0]))
