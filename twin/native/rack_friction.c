/* The rack's dry friction as a MuJoCo passive plugin: Stribeck friction and a friction map
 * over the rail, set on the cart's friction constraint every physics step, in the physics
 * engine's own loop (mj_step, mujoco.rollout on its threads), at native speed.
 *
 * MuJoCo's frictionloss has one level. The level of the cart's dry friction is
 *
 *     F(x, x_dot) = sliding + map(x) + stribeck * exp(-(x_dot / v_s)^2)      (N)
 *
 * where sliding is the model's dof_frictionloss of the cart (twin/model.py sets it to
 * cart_friction), map is piecewise linear between knots evenly spaced from x_lo to x_hi (held
 * at the end knots beyond them), and the rest comes from the model's custom numeric
 * "rack_friction" = [dof, stribeck, v_s, x_lo, x_hi, knot_0, ..., knot_{n-1}] (N, m/s, m).
 * Every value is read from the model at each step, so many models with their own values can
 * share the MjData of a rollout thread.
 *
 * How: mj_fwdPosition makes the constraint rows (the cart's frictionloss row with
 * efc_frictionloss = dof_frictionloss); the passive stage, where this plugin runs, comes
 * after it and before the constraint solver; the plugin overwrites that row's level with
 * F(qpos, qvel) of this step. It is the same as setting dof_frictionloss from the state before
 * each mj_step (tests/test_simrig.py holds the two bit for bit). A level below
 * MIN_LEVEL is held there: a friction row cannot go negative.
 */
#include <math.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define LAW "rack_friction"
#define HEADER 5
#define MIN_LEVEL 0.0

static int nstate(const mjModel* m, int instance) { return 0; }

static int init(const mjModel* m, mjData* d, int instance) { return 0; }

static void reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data, int instance) {}

/* The level (N) of the law p (n values) at cart position x (m) and velocity v (m/s). */
static mjtNum level(const mjtNum* p, int n, mjtNum sliding, mjtNum x, mjtNum v) {
  mjtNum f = sliding;
  int knots = n - HEADER;
  if (knots == 1) {
    f += p[HEADER];
  } else if (knots > 1) {
    mjtNum lo = p[3], hi = p[4];
    mjtNum t = (x - lo) / (hi - lo) * (knots - 1);
    if (t <= 0) {
      f += p[HEADER];
    } else if (t >= knots - 1) {
      f += p[HEADER + knots - 1];
    } else {
      int i = (int)floor(t);
      mjtNum a = p[HEADER + i], b = p[HEADER + i + 1];
      f += a + (t - i) * (b - a);
    }
  }
  if (p[1] > 0) {
    mjtNum r = v / p[2];
    f += p[1] * exp(-(r * r));
  }
  return f > MIN_LEVEL ? f : MIN_LEVEL;
}

static void compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  int id = mj_name2id(m, mjOBJ_NUMERIC, LAW);
  if (id < 0) return;
  int n = m->numeric_size[id];
  if (n < HEADER) return;
  const mjtNum* p = m->numeric_data + m->numeric_adr[id];
  int dof = (int)p[0];
  if (dof < 0 || dof >= m->nv) return;
  mjtNum x = d->qpos[m->jnt_qposadr[m->dof_jntid[dof]]];
  mjtNum f = level(p, n, m->dof_frictionloss[dof], x, d->qvel[dof]);
  for (int i = 0; i < d->nefc; i++) {
    if (d->efc_type[i] == mjCNSTR_FRICTION_DOF && d->efc_id[i] == dof) {
      d->efc_frictionloss[i] = f;
    }
  }
}

mjPLUGIN_LIB_INIT(rack_friction) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = "cartpole.rack_friction";
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;
  plugin.nattribute = 0;
  plugin.attributes = NULL;
  plugin.nstate = nstate;
  plugin.init = init;
  plugin.reset = reset;
  plugin.compute = compute;
  mjp_registerPlugin(&plugin);
}
