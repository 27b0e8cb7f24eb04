// MuJoCo engine plugin "dualarm.monitor": the energy monitor's per-step MuJoCo quantities as a
// sensor plugin, so the monitor reads contiguous sensordata blocks instead of re-running
// mj_fwdPosition + mj_fwdVelocity on a scratch MjData for every state
// (dualarm_sim/monitor/energy_monitor.py EnergyMonitor.observe is the reference).
//
// Stage: mjSTAGE_VEL, computed in mj_sensorVel of the step's first forward pass, i.e. at the
// state the step starts from (RK4's later stages skip sensors), so after mj_step the
// sensordata describes the PRE-step state x_k; the runner evaluates the last state once more
// (dualarm_sim/monitor/in_step.py). Per state, in this order (row-major, world frame):
//   qpos (nq), qvel (nv), tool positions p (2 x 3), tool rotations R (2 x 9), grasp p_G (3),
//   R_G (9), tool Jacobians J (2 x 6 x nv: linear rows then angular, mj_jacSite), M qd (nv),
//   qfrc_gravcomp (nv), MuJoCo's energies (potential, kinetic: mj_energyPos/Vel), xipos
//   (nbody x 3), actuator_force (nu; at this stage still the previous step's: in sampled mode
//   the torque held during step k - 1, which the monitor books).
// Configuration: leader_site, follower_site, grasp_site.
#include <stdio.h>
#include <string.h>

#include <mujoco/mjplugin.h>
#include <mujoco/mujoco.h>

#define PLUGIN_NAME "dualarm.monitor"

static const char* const kAttributes[] = {"leader_site", "follower_site", "grasp_site"};
#define NATTRIBUTE ((int)(sizeof(kAttributes) / sizeof(kAttributes[0])))

// Sites of an instance (leader tool, follower tool, grasp); 0 if all three exist.
static int sites(int out[3], const mjModel* m, int instance) {
  for (int i = 0; i < NATTRIBUTE; i++) {
    const char* name = mj_getPluginConfig(m, instance, kAttributes[i]);
    out[i] = name && *name ? mj_name2id(m, mjOBJ_SITE, name) : -1;
    if (out[i] < 0) {
      mju_warning(PLUGIN_NAME ": config '%s': unknown site '%s'", kAttributes[i],
                  name ? name : "");
      return -1;
    }
  }
  return 0;
}

static int monitor_nsensordata(const mjModel* m, int instance, int sensor_id) {
  return m->nq + m->nv + 36 + 12 * m->nv + 2 * m->nv + 2 + 3 * m->nbody + m->nu;
}

static int monitor_nstate(const mjModel* m, int instance) { return 0; }

static int monitor_init(const mjModel* m, mjData* d, int instance) {
  int s[3];
  return sites(s, m, instance);
}

static void monitor_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                          int instance) {}

static void monitor_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  int s[3];
  if (sites(s, m, instance)) return;  // init refused this configuration
  int sensor = -1;
  for (int i = 0; i < m->nsensor; i++) {
    if (m->sensor_type[i] == mjSENS_PLUGIN && m->sensor_plugin[i] == instance) {
      sensor = i;
      break;
    }
  }
  if (sensor < 0) return;
  int nq = m->nq, nv = m->nv;
  mjtNum* out = d->sensordata + m->sensor_adr[sensor];
  mju_copy(out, d->qpos, nq); out += nq;
  mju_copy(out, d->qvel, nv); out += nv;
  for (int a = 0; a < 2; a++) { mju_copy(out, d->site_xpos + 3*s[a], 3); out += 3; }
  for (int a = 0; a < 2; a++) { mju_copy(out, d->site_xmat + 9*s[a], 9); out += 9; }
  mju_copy(out, d->site_xpos + 3*s[2], 3); out += 3;
  mju_copy(out, d->site_xmat + 9*s[2], 9); out += 9;
  for (int a = 0; a < 2; a++) {
    mj_jacSite(m, d, out, out + 3*nv, s[a]);
    out += 6*nv;
  }
  mj_mulM(m, d, out, d->qvel); out += nv;
  mju_copy(out, d->qfrc_gravcomp, nv); out += nv;
  mj_energyPos(m, d);  // the same values MuJoCo writes when mjENBL_ENERGY is on
  mj_energyVel(m, d);
  mju_copy(out, d->energy, 2); out += 2;
  mju_copy(out, d->xipos, 3*m->nbody); out += 3*m->nbody;
  mju_copy(out, d->actuator_force, m->nu);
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
  plugin.reset = monitor_reset;
  plugin.compute = monitor_compute;
  mjp_registerPlugin(&plugin);
}
