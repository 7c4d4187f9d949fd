"""Physics cost of `unscrew_thread` model variants in MJX (bare `mjx.step`, arm targets moving).

    python3 scripts/gpu/profile_variants.py [N_WORLDS] [env,envfull,v0,it4,it2,nofl,fixed,cg,...]

Variants: v0 the full robot (23 dofs); it4/it2 fewer solver iterations; nofric/nolim/nofl robot
joint friction and/or limits off; fixonly/fixed torso, head and fingers welded (16 dofs; `fixed`
also without robot friction and limits = the lean task scene); cg the CG solver; env/envfull
`env.step` of the lean / full scene. Writes $OUT/prof.json. On this 2-core CPU (64 worlds):
v0 316 ms per control step, fixonly 229, nofric 264, nolim 290; the lean scene ~1.7x faster.
"""
import json, os, sys, time
import jax, jax.numpy as jnp, mujoco
from mujoco import mjx
from bottlefarm.assets import constants as C, scenes
from bottlefarm import mjx_env

N = int(sys.argv[1]) if len(sys.argv) > 1 else 16384
OUT = os.environ.get("OUT", "/tmp")
NSUB = 25
rows = []

def robot_joints(m):
    return [j for j in range(m.njnt) if not m.joint(j).name.startswith("cap")]

def variant(name, iters=8, ls=8, nofric=False, nolim=False, fixed=False, solver=None):
    if fixed:
        spec = scenes.unscrew_spec(with_bottle=True)
        for k in list(spec.keys): spec.delete(k)
        drop = [C.TORSO_JOINT, *C.HEAD_JOINTS, *C.FINGER_JOINTS["left"], *C.FINGER_JOINTS["right"]]
        for a in list(spec.actuators):
            if a.target in drop: spec.delete(a)
        for j in drop: spec.delete(spec.joint(j))
        m = spec.compile()
    else:
        m = scenes.load("unscrew_thread").__copy__()
    m.opt.iterations, m.opt.ls_iterations = iters, ls
    if solver == "cg": m.opt.solver = mujoco.mjtSolver.mjSOL_CG
    for j in robot_joints(m):
        if nofric: m.dof_frictionloss[m.jnt_dofadr[j]] = 0
        if nolim: m.jnt_limited[j] = 0
    return name, m

def bench(name, m):
    d0 = mujoco.MjData(m)
    if m.nkey: mujoco.mj_resetDataKeyframe(m, d0, 0)
    mujoco.mj_forward(m, d0)
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, d0)
    ctrl0 = jnp.asarray(d0.ctrl)
    lo, hi = jnp.asarray(m.actuator_ctrlrange[:, 0]), jnp.asarray(m.actuator_ctrlrange[:, 1])
    # moving targets: every control step nudges each actuator (like a policy acting)
    def ctrl_step(d, t):
        c = jnp.clip(ctrl0 + 0.2 * jnp.sin(0.3 * t), lo, hi)
        d = d.replace(ctrl=c)
        return jax.lax.fori_loop(0, NSUB, lambda _, x: mjx.step(mx, x), d)
    f = jax.jit(jax.vmap(ctrl_step, in_axes=(0, None)))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (N,) + x.shape), dx)
    batch = jax.device_put(batch, jax.devices()[0])
    t0 = time.perf_counter(); out = f(batch, 0.0); jax.block_until_ready(out); comp = time.perf_counter() - t0
    n = 10; t0 = time.perf_counter()
    for i in range(n): out = f(out, float(i + 1))
    jax.block_until_ready(out); dt = (time.perf_counter() - t0) / n
    row = dict(variant=name, nv=m.nv, compile_s=comp, phys_per_s=N * NSUB / dt, ms_per_ctrl=dt * 1e3,
               nan=bool(jnp.isnan(out.qpos).any()))
    rows.append(row); print(row, flush=True)
    json.dump(dict(N=N, device=jax.devices()[0].device_kind, rows=rows), open(f"{OUT}/prof.json", "w"), indent=1)

def env_bench(**kw):
    env = mjx_env.make("unscrew_thread", **kw)
    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(0), N), jax.devices()[0])
    st = jax.jit(jax.vmap(env.reset))(keys)
    a = jax.device_put(jnp.tile(jnp.array([0.5, -0.5]), (N, 1)), jax.devices()[0])
    f = jax.jit(jax.vmap(env.step))
    t0 = time.perf_counter(); st = f(st, a); jax.block_until_ready(st); comp = time.perf_counter() - t0
    n = 10; t0 = time.perf_counter()
    for _ in range(n): st = f(st, a)
    jax.block_until_ready(st); dt = (time.perf_counter() - t0) / n
    row = dict(variant="env.step " + str(kw), compile_s=comp, phys_per_s=N * NSUB / dt, ms_per_ctrl=dt * 1e3)
    rows.append(row); print(row, flush=True)
    json.dump(dict(N=N, device=jax.devices()[0].device_kind, rows=rows), open(f"{OUT}/prof.json", "w"), indent=1)

which = sys.argv[2].split(",") if len(sys.argv) > 2 else ["env", "v0", "it4", "it2", "nofl", "fixed", "cg"]
V = {"v0": dict(), "it4": dict(iters=4, ls=4), "it2": dict(iters=2, ls=4), "it1": dict(iters=1, ls=4),
     "nofl": dict(nofric=True, nolim=True), "fixed": dict(nofric=True, nolim=True, fixed=True), "cg": dict(solver="cg"), "fixonly": dict(fixed=True), "nofric": dict(nofric=True), "nolim": dict(nolim=True)}
for w in which:
    if w == "env": env_bench()
    elif w == "envfull": env_bench(lean_scene=False)
    elif w == "envit4": env_bench(mjx_solver_iterations=4, mjx_ls_iterations=4)
    else: bench(w, variant(w, **V[w])[1])
