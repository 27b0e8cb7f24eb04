// MuJoCo engine plugin "dualarm.monitor": the energy monitor's per-state quantities as a sensor
// plugin, so the monitor reads contiguous sensordata blocks instead of re-running
// mj_fwdPosition + mj_fwdVelocity on a scratch MjData and the block arithmetic in numpy for
// every state (dualarm_sim/monitor/energy_monitor.py EnergyMonitor.observe and _process are
// the reference).
//
// Stage: mjSTAGE_VEL, computed in mj_sensorVel of the step's first forward pass, i.e. at the
// state the step starts from (RK4's later stages skip sensors), so after mj_step the
// sensordata describes the PRE-step state x_k; the runner evaluates the last state once more
// (dualarm_sim/monitor/in_step.py). Per state, in this order (row-major, world frame; the
// layout native/monitor_mjcf.py SensorLayout describes):
//   MuJoCo's quantities: qpos (nq), qvel (nv), tool positions p (2 x 3), tool rotations R
//   (2 x 9), grasp p_G (3), R_G (9), tool Jacobians J (2 x 6 x nv: linear rows then angular,
//   mj_jacSite), M qd (nv), qfrc_gravcomp (nv), MuJoCo's energies (potential, kinetic:
//   mj_energyPos/Vel), xipos (nbody x 3), actuator_force (nu; at this stage still the
//   previous step's: in sampled mode the torque held during step k - 1, which is booked);
//   the audit's: the law's segment setpoint sp (30) and follow (1: carried along the path to
//   t_k = k h), tool twists xdot (2 x 6), spring wrench F_s (6), the law's W (2 x 6, law_core.h
//   dl_law at the state and sp, the true F_s: the continuous law, as EnergyMonitor._law),
//   tau_law = J^T W + c qd (nv), V_kinetic (1/2 qd^T M qd per arm, weighted as in V),
//   kinetic_joint_space, V_potential, V_spring, energy_mujoco_spring (MuJoCo's potential minus
//   gravity's), dVdt_predicted, P_joint_damping, P_injected, P_follower_damping, P_sampling,
//   P_saturation, P_ref (lyapunov.h), tau (nv: tau_cmd + gravcomp clamped by the arms'
//   actuatorfrcrange), saturated_joint (nv: 1 where clamped), speed (2 x 2: per arm |v|, |w|).
// The law's numbers (strategy, gains, ks, kr, sites, path, mode) are the law plugin
// instance's own configuration (law_config.h); the only configuration here is p_G_home (3
// numbers [m], the load's grasp position at home, PF's potential).
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mjplugin.h>
#include <mujoco/mujoco.h>

#include "law_config.h"
#include "law_core.h"
#include "law_path.h"
#include "lyapunov.h"

#define PLUGIN_NAME "dualarm.monitor"
#define NAUDIT_SCALARS 12  // V_kinetic .. P_ref

static const char* const kAttributes[] = {"p_G_home"};
#define NATTRIBUTE ((int)(sizeof(kAttributes) / sizeof(kAttributes[0])))

// What the monitor reads from the model and its configuration, cached per mjData
// (plugin_data) so a step parses no strings: re-read when the model (pointer and sizes), the
// monitor's configuration bytes or the law's sites differ from the cached ones.
typedef struct {
  const mjModel* m;
  int nv, nu, nbody, nsensor;
  char* attr;       // copy of this instance's configuration bytes (p_G_home)
  int attr_len;
  int law_site[2];  // the law's tool sites the arms below were found from
  int law, sensor;  // the law instance, this plugin's sensor
  mjtNum home[3];   // p_G_home [m]
  int* arm;         // per dof: 0 leader chain, 1 follower chain, -1 neither (nv)
  mjtNum* limit;    // per dof: the law's actuated joints' actuatorfrcrange upper bound, else inf
  int* act_dof;     // per actuator: the dof a law actuator drives, -1 other actuators (nu)
} mon_cache;

// The one dualarm.law instance of m, or -1 (none or several: writes why into err).
static int law_instance(const mjModel* m, char* err, int err_sz) {
  int found = -1, n = 0;
  for (int i = 0; i < m->nplugin; i++) {
    const mjpPlugin* p = mjp_getPluginAtSlot(m->plugin[i]);
    if (p && p->name && !strcmp(p->name, DL_LAW_PLUGIN_NAME)) {
      found = i;
      n++;
    }
  }
  if (n != 1) {
    snprintf(err, err_sz, "needs exactly one %s plugin instance in the model, found %d",
             DL_LAW_PLUGIN_NAME, n);
    return -1;
  }
  return found;
}

static int read_home(mjtNum p_G_home[3], const mjModel* m, int instance, char* err,
                     int err_sz) {
  const char* text = mj_getPluginConfig(m, instance, "p_G_home");
  const char* c = text ? text : "";
  for (int i = 0; i < 3; i++) {
    char* end;
    p_G_home[i] = strtod(c, &end);
    if (end == c || !isfinite(p_G_home[i])) {
      snprintf(err, err_sz, "config 'p_G_home' must hold 3 finite numbers, got '%s'",
               text ? text : "");
      return -1;
    }
    c = end;
  }
  while (*c == ' ' || *c == '\t' || *c == '\n') c++;
  if (*c) {
    snprintf(err, err_sz, "config 'p_G_home' must hold 3 finite numbers, got '%s'", text);
    return -1;
  }
  return 0;
}

static int monitor_nsensordata(const mjModel* m, int instance, int sensor_id) {
  int nq = m->nq, nv = m->nv;
  int mujoco_part = nq + nv + 36 + 12 * nv + 2 * nv + 2 + 3 * m->nbody + m->nu;
  int audit_part = DL_SETPOINT_SIZE + 1 + 12 + 6 + 12 + nv + NAUDIT_SCALARS + 2 * nv + 4;
  return mujoco_part + audit_part;
}

static int monitor_nstate(const mjModel* m, int instance) { return 0; }

static void free_cache(mon_cache* c) {
  if (!c) return;
  free(c->attr);
  free(c->arm);
  free(c->limit);
  free(c->act_dof);
  free(c);
}

// (Re)fill the cache for model m if it was read from another one; 0 on success.
static int refresh(mon_cache* c, const mjModel* m, int instance, const dl_config* cfg,
                   char* err, int err_sz) {
  const char* attr = m->plugin_attr + m->plugin_attradr[instance];
  int len = (int)strlen(attr) + 1;  // one attribute: one null-terminated string
  if (c->m == m && c->nv == m->nv && c->nu == m->nu && c->nbody == m->nbody &&
      c->nsensor == m->nsensor && c->attr_len == len && !memcmp(c->attr, attr, len) &&
      (!cfg || (c->law_site[0] == cfg->tool_site[0] && c->law_site[1] == cfg->tool_site[1]))) {
    return 0;
  }
  c->m = NULL;
  int law = law_instance(m, err, err_sz);
  if (law < 0 || read_home(c->home, m, instance, err, err_sz)) return -1;
  c->sensor = -1;
  for (int i = 0; i < m->nsensor; i++) {
    if (m->sensor_type[i] == mjSENS_PLUGIN && m->sensor_plugin[i] == instance) {
      c->sensor = i;
      break;
    }
  }
  char* copy = (char*)realloc(c->attr, len);
  int* arm = (int*)realloc(c->arm, sizeof(int) * (m->nv ? m->nv : 1));
  mjtNum* limit = (mjtNum*)realloc(c->limit, sizeof(mjtNum) * (m->nv ? m->nv : 1));
  int* act_dof = (int*)realloc(c->act_dof, sizeof(int) * (m->nu ? m->nu : 1));
  if (copy) c->attr = copy;
  if (arm) c->arm = arm;
  if (limit) c->limit = limit;
  if (act_dof) c->act_dof = act_dof;
  if (!copy || !arm || !limit || !act_dof) {
    snprintf(err, err_sz, "out of memory");
    return -1;
  }
  memcpy(c->attr, attr, len);
  c->attr_len = len;
  c->law = law;
  // Per-dof arm (EnergyMonitor._w_dof: the leader's chain, then the follower's) and torque
  // limits (the law's actuated dofs: actuatorfrcrange's upper bound, like Arm.torque_limit).
  for (int j = 0; j < m->nv; j++) {
    c->arm[j] = -1;
    c->limit[j] = INFINITY;
  }
  c->law_site[0] = c->law_site[1] = -1;
  if (cfg) {
    for (int a = 0; a < 2; a++) {
      c->law_site[a] = cfg->tool_site[a];
      for (int b = m->site_bodyid[cfg->tool_site[a]]; b > 0; b = m->body_parentid[b]) {
        for (int j = 0; j < m->body_dofnum[b]; j++) c->arm[m->body_dofadr[b] + j] = a;
      }
    }
  }
  for (int a = 0; a < m->nu; a++) {
    c->act_dof[a] = -1;
    if (m->actuator_plugin[a] == law && m->actuator_trntype[a] == mjTRN_JOINT) {
      int jnt = m->actuator_trnid[2*a];
      c->act_dof[a] = m->jnt_dofadr[jnt];
      c->limit[m->jnt_dofadr[jnt]] = m->jnt_actfrcrange[2*jnt + 1];
    }
  }
  c->m = m;
  c->nv = m->nv;
  c->nu = m->nu;
  c->nbody = m->nbody;
  c->nsensor = m->nsensor;
  return 0;
}

static int monitor_init(const mjModel* m, mjData* d, int instance) {
  char err[512];
  mon_cache* c = (mon_cache*)calloc(1, sizeof(mon_cache));
  if (!c) {
    mju_warning(PLUGIN_NAME ": out of memory");
    return -1;
  }
  // the law's configuration is read when first computed (its own init may come later)
  if (refresh(c, m, instance, NULL, err, sizeof(err))) {
    mju_warning(PLUGIN_NAME ": %s", err);
    free_cache(c);
    return -1;
  }
  c->m = NULL;  // re-read with the law's sites at the first compute
  d->plugin_data[instance] = (uintptr_t)c;
  return 0;
}

static void monitor_destroy(mjData* d, int instance) {
  free_cache((mon_cache*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void monitor_copy(mjData* dest, const mjModel* m, const mjData* src, int instance) {
  // as law_plugin.c law_copy: keep dest's own cache; allocate only if it has none or src's
  if (!dest->plugin_data[instance] || dest->plugin_data[instance] == src->plugin_data[instance]) {
    monitor_init(m, dest, instance);
  }
}

static void monitor_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                          int instance) {}

static void monitor_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  char err[512];
  mon_cache* c = (mon_cache*)d->plugin_data[instance];
  if (!c) return;  // init refused this configuration
  int law = c->m == m ? c->law : law_instance(m, err, sizeof(err));
  const dl_config* cfg = law < 0 ? NULL : dl_law_config(m, d, law);
  if (!cfg || refresh(c, m, instance, cfg, err, sizeof(err)) || c->sensor < 0) {
    return;  // the law (or this plugin) refused its configuration: nothing is written
  }
  int sensor = c->sensor;
  const mjtNum* home = c->home;
  const dl_gains* g = &cfg->gains;
  int nq = m->nq, nv = m->nv;
  mjtNum* out = d->sensordata + m->sensor_adr[sensor];
  dl_state s;
  mjtNum* J = out + nq + nv + 36;  // the row's Jacobian slot
  dl_measure(&s, J, m, d, cfg->tool_site, cfg->grasp_site, g);
  mju_copy(out, d->qpos, nq); out += nq;
  mju_copy(out, d->qvel, nv); out += nv;
  for (int a = 0; a < 2; a++) { mju_copy3(out, s.p[a]); out += 3; }
  for (int a = 0; a < 2; a++) { mju_copy(out, s.R[a], 9); out += 9; }
  mju_copy3(out, s.p_G); out += 3;
  mju_copy(out, s.R_G, 9); out += 9;
  out += 12 * nv;  // J, written by dl_measure
  mj_markStack(d);
  mjtNum* Mqd = out;
  mj_mulM(m, d, out, d->qvel); out += nv;
  mju_copy(out, d->qfrc_gravcomp, nv); out += nv;
  mj_energyPos(m, d);  // the same values MuJoCo writes when mjENBL_ENERGY is on
  mj_energyVel(m, d);
  mju_copy(out, d->energy, 2); out += 2;
  mju_copy(out, d->xipos, 3*m->nbody); out += 3*m->nbody;
  mju_copy(out, d->actuator_force, m->nu); out += m->nu;

  // The law's setpoint at state k, carried along the path to t_k = k h (the monitor's grid,
  // not the accumulated d->time, which differs from it in the last bits).
  const mjtNum* st = d->plugin_state + m->plugin_stateadr[law];
  mjtNum h = m->opt.timestep, t = round(d->time / h) * h;
  int follow = cfg->o_follow >= 0 && st[cfg->o_follow] != 0;
  dl_setpoint sp;
  dl_setpoint_unpack(&sp, st);
  mju_copy(out, st, DL_SETPOINT_SIZE); out += DL_SETPOINT_SIZE;
  *out++ = follow;
  if (follow) dl_path_move(&sp, &cfg->path, t);
  for (int a = 0; a < 2; a++) { mju_copy(out, s.xdot[a], 6); out += 6; }
  mju_copy(out, s.F_s, 6); out += 6;
  mjtNum W[2][6];
  dl_law(W, &s, &sp, g);
  for (int a = 0; a < 2; a++) { mju_copy(out, W[a], 6); out += 6; }
  mjtNum* tau_law = out;
  dl_joint_torque(tau_law, J, W, d->qvel, nv, g->joint_power_injection);
  out += nv;

  mjtNum w[2];  // kinetic weights (leader, follower) of V
  dl_kinetic_weights(w, g);
  const mjtNum* limit = c->limit;
  mjtNum* tau_cmd = mj_stackAllocNum(d, nv);
  if (cfg->sampled) {  // the torque held during step k - 1 (the plugin's actuators' force)
    mju_zero(tau_cmd, nv);
    for (int a = 0; a < m->nu; a++) {
      if (c->act_dof[a] >= 0) tau_cmd[c->act_dof[a]] = d->actuator_force[a];
    }
  } else {
    mju_copy(tau_cmd, tau_law, nv);
  }
  const mjtNum* qd = d->qvel;
  mjtNum kin_w = 0, kin = 0, P_damp = 0, P_inj = 0, P_samp = 0, P_sat = 0;
  mjtNum* tau = out + NAUDIT_SCALARS;
  mjtNum* saturated = tau + nv;
  for (int j = 0; j < nv; j++) {
    mjtNum kin_j = 0.5 * qd[j] * Mqd[j];  // M is block diagonal: per-arm sums are exact
    mjtNum w_j = c->arm[j] < 0 ? 0.0 : w[c->arm[j]];
    mjtNum wq = w_j * qd[j];
    kin += kin_j;
    kin_w += kin_j * w_j;
    P_damp -= wq * m->dof_damping[j] * qd[j];
    P_inj += wq * qd[j];
    P_samp += wq * (tau_cmd[j] - tau_law[j]);
    mjtNum total = tau_cmd[j] + d->qfrc_gravcomp[j];
    // NaN passes unclamped and counts as clamped, as np.clip and != do
    mjtNum clamped = total < -limit[j] ? -limit[j] : (total > limit[j] ? limit[j] : total);
    P_sat += wq * (clamped - total);
    tau[j] = clamped;
    saturated[j] = clamped != total;
  }
  mjtNum U_gravity = 0;
  for (int b = 0; b < m->nbody; b++) {
    U_gravity -= m->body_mass[b] * mju_dot3(d->xipos + 3*b, m->opt.gravity);
  }
  mjtNum P_follower = 0;
  if (g->strategy == DL_PF && (g->follower_kv != 0 || g->follower_kv_rot != 0)) {
    mjtNum lin = 0, ang = 0;
    for (int i = 0; i < 3; i++) {
      lin += s.xdot[1][i] * s.xdot[1][i];
      ang += s.xdot[1][3+i] * s.xdot[1][3+i];
    }
    P_follower = -w[1] * (g->follower_kv * lin + g->follower_kv_rot * ang);
  }
  mjtNum P_ref = 0;
  if (cfg->path.n) {  // moving targets (References.rates: zero after the path ends)
    mjtNum twists[2][6], F_d_dot[6];
    dl_reference_rates(twists, F_d_dot, &cfg->path, &sp, t);
    P_ref = dl_reference_power(g, home, &s, &sp, twists, F_d_dot);
  }
  *out++ = kin_w;                                  // V_kinetic
  *out++ = kin;                                    // kinetic_joint_space
  *out++ = dl_potential(g, home, &s, &sp);         // V_potential
  *out++ = dl_spring_energy(g, &s);                // V_spring
  *out++ = d->energy[0] - U_gravity;               // energy_mujoco_spring
  *out++ = dl_predicted_dissipation(g, s.xdot);    // dVdt_predicted
  *out++ = P_damp;                                 // P_joint_damping
  *out++ = g->joint_power_injection * P_inj;       // P_injected
  *out++ = P_follower;                             // P_follower_damping
  *out++ = cfg->sampled ? P_samp : 0;              // P_sampling
  *out++ = P_sat;                                  // P_saturation
  *out++ = P_ref;                                  // P_ref
  out += 2 * nv;  // tau, saturated_joint (above)
  for (int a = 0; a < 2; a++) {
    *out++ = mju_norm3(s.xdot[a]);
    *out++ = mju_norm3(s.xdot[a] + 3);
  }
  mj_freeStack(d);
}

mjPLUGIN_LIB_INIT(dualarm_monitor) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = PLUGIN_NAME;
  plugin.capabilityflags = mjPLUGIN_SENSOR;
  plugin.needstage = mjSTAGE_VEL;
  plugin.nattribute = NATTRIBUTE;
  plugin.attributes = kAttributes;
  plugin.nstate = monitor_nstate;
  plugin.nsensordata = monitor_nsensordata;
  plugin.init = monitor_init;
  plugin.destroy = monitor_destroy;
  plugin.copy = monitor_copy;
  plugin.reset = monitor_reset;
  plugin.compute = monitor_compute;
  mjp_registerPlugin(&plugin);
}
