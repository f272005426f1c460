import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import DT, holding, make_sim

from forcegrip_rl.control import GripController


class Balance(GripController):
    def __init__(self, *a, kb=0.3, kx=0.0, kv=0.0, hold_squeeze=None, **k):
        super().__init__(*a, **k)
        self.kb, self.kx, self.kv, self.hold_squeeze = kb, kx, kv, hold_squeeze
        self.rel = None

    @torch.no_grad()
    def act(self, sim, target_kgf):
        cfg = self.cfg
        target = torch.as_tensor(target_kgf, dtype=torch.float32).expand(self.num_worlds)
        self.command = torch.minimum(target.clamp_min(cfg.min_kgf), self.command + cfg.ramp_kgf)
        if self.hold_squeeze is not None:
            self.command = torch.where(
                sim.held, torch.minimum(self.command, torch.tensor(self.hold_squeeze)), self.command
            )
        error = self.command - sim.grip_kgf
        f = sim.contact_force  # (N,19,3) on hand colliders from object
        fd = torch.einsum("ncx,cd->ndx", f, self._digit_caps)  # (N,5,3)
        mag = f.norm(dim=-1) @ self._digit_caps
        net_on_obj = -f.sum(1)  # N
        n_d = -fd / fd.norm(dim=-1, keepdim=True).clamp_min(1e-6)  # direction digit pushes object
        push = (net_on_obj[:, None, :] * n_d).sum(-1) / 9.81  # kgf, >0: digit d pushes along net
        regulate = (cfg.gain * error)[:, None] - self.kb * push
        if self.rel is None:
            self.rel = sim.object_pos.clone()
        self.rel = torch.where(sim.held[:, None], sim.object_pos, self.rel)
        dx = sim.object_pos - self.rel  # drift since release [m]
        regulate = regulate - self.kx * (dx[:, None, :] * n_d).sum(-1) * 100  # per cm
        regulate = regulate.clamp(-cfg.max_action, cfg.max_action)
        approach = torch.where(error > 0.0, cfg.approach_rate, 0.0)[:, None].expand_as(mag)
        closing = torch.where(mag > cfg.touch_kgf, regulate, approach)
        return -(closing @ self._digit_dofs).clamp(-1.0, 1.0)


def run(objects="training", worlds=8, seed=0, hold_time=0.5, levels=11, **ck):
    sim = make_sim(objects, worlds, seed, {"hold_time": hold_time})
    ctrl = Balance(num_worlds=worlds, **ck)
    per = round(1.0 / DT)
    settle = round(0.3 / DT)
    pre = round(hold_time / DT) + per
    for _ in range(pre):
        sim.step(ctrl.act(sim, torch.zeros(worlds)))
    h0 = holding(sim).float().mean().item()
    errs = []
    T = []
    G = []
    for k in range(levels):
        u = k / (levels - 1)
        tgt = torch.full((worlds,), 10 * u)
        e = []
        for i in range(per):
            sim.step(ctrl.act(sim, tgt))
            if i >= settle:
                h = holding(sim)
                e.append((sim.grip_kgf - tgt).abs()[h])
                T.append(tgt[h])
                G.append(sim.grip_kgf[h].clone())
        e = torch.cat(e)
        errs.append(round(float(e.median()), 2) if e.numel() else None)
    t, g = torch.cat(T), torch.cat(G)
    r = float(torch.corrcoef(torch.stack([t, g]))[0, 1]) if t.numel() > 2 and g.std() > 0 else 0
    return {"after_grasp": h0, "end": holding(sim).float().mean().item(), "r": round(r, 3), "errs": errs}


if __name__ == "__main__":
    import ast

    kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
    t = time.time()
    print(kw, run(**kw), round(time.time() - t), "s", flush=True)
