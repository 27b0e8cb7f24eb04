// MuJoCo engine plugin "dualarm.law": the PP/PF laws of law_core.h as an actuator plugin.
//
// One instance drives every actuator that names it (the arms' 12 joint actuators): in
// mj_fwdActuation, at every call of mj_forward inside mj_step (all four RK4 stages), it writes
// actuator_force = tau = J^T W for its actuators, exactly where a motor's ctrl would go. MuJoCo
// then adds the actuator-routed gravity compensation and clamps the total by the joints'
// actuatorfrcrange, as for the Python callback's motors.
//
// Configuration (MJCF <instance><config key= value=/>): strategy ("pp" | "pf"), kp, kv (3),
// kp_rot, kv_rot, kf (6), follower_kv, follower_kv_rot, joint_power_injection, ks, kr,
// leader_site, follower_site, grasp_site, setpoint (30: p_1d, R_1d, p_2d, R_2d, F_d).
// State (plugin_state, so mj_getState/mj_setState carry it): the active setpoint (30), set to
// the configured one on every reset; the Python runner rewrites it at step boundaries.
//
// The parsed configuration is cached per mjData, keyed by the model pointer AND the bytes of
// the instance's configuration, so one mjData stepping several models (rollout model lists)
// re-reads the configuration of the model it is given.
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mjplugin.h>
#include <mujoco/mujoco.h>

#include "law_core.h"

#define PLUGIN_NAME "dualarm.law"

static const char* const kAttributes[] = {
  "strategy", "kp", "kv", "kp_rot", "kv_rot", "kf", "follower_kv", "follower_kv_rot",
  "joint_power_injection", "ks", "kr", "leader_site", "follower_site", "grasp_site",
  "setpoint",
};
#define NATTRIBUTE ((int)(sizeof(kAttributes) / sizeof(kAttributes[0])))

typedef struct {
  dl_gains gains;
  int tool_site[2], grasp_site;
  mjtNum setpoint[DL_SETPOINT_SIZE];
} dl_config;

typedef struct {
  const mjModel* m;  // model the configuration was read from
  char* attr;        // copy of that instance's configuration bytes
  int attr_len;
  dl_config cfg;
} dl_cache;

// Parse exactly n numbers from a config value; 0 on success, else writes why into err.
static int parse_numbers(mjtNum* out, int n, const char* key, const char* text, char* err,
                         int err_sz) {
  const char* c = text ? text : "";
  for (int i = 0; i < n; i++) {
    char* end;
    errno = 0;
    double v = strtod(c, &end);
    if (end == c || errno) {
      snprintf(err, err_sz, "config '%s' must hold %d numbers, got '%s'", key, n, text);
      return -1;
    }
    out[i] = v;
    c = end;
  }
  while (*c == ' ' || *c == '\t' || *c == '\n') c++;
  if (*c) {
    snprintf(err, err_sz, "config '%s' must hold %d numbers, got '%s'", key, n, text);
    return -1;
  }
  return 0;
}

static int parse_site(int* id, const mjModel* m, const char* key, const char* name, char* err,
                      int err_sz) {
  *id = name && *name ? mj_name2id(m, mjOBJ_SITE, name) : -1;
  if (*id < 0) {
    snprintf(err, err_sz, "config '%s': unknown site '%s'", key, name ? name : "");
    return -1;
  }
  return 0;
}

static int read_config(dl_config* cfg, const mjModel* m, int instance, char* err, int err_sz) {
  const char* strategy = mj_getPluginConfig(m, instance, "strategy");
  if (strategy && !strcmp(strategy, "pp")) {
    cfg->gains.strategy = DL_PP;
  } else if (strategy && !strcmp(strategy, "pf")) {
    cfg->gains.strategy = DL_PF;
  } else {
    snprintf(err, err_sz, "config 'strategy' must be 'pp' or 'pf', got '%s'",
             strategy ? strategy : "");
    return -1;
  }
  dl_gains* g = &cfg->gains;
  struct { const char* key; mjtNum* out; int n; } numbers[] = {
    {"kp", g->kp, 3}, {"kv", g->kv, 3}, {"kp_rot", &g->kp_rot, 1}, {"kv_rot", &g->kv_rot, 1},
    {"kf", g->kf, 6}, {"follower_kv", &g->follower_kv, 1},
    {"follower_kv_rot", &g->follower_kv_rot, 1},
    {"joint_power_injection", &g->joint_power_injection, 1}, {"ks", &g->ks, 1},
    {"kr", &g->kr, 1}, {"setpoint", cfg->setpoint, DL_SETPOINT_SIZE},
  };
  for (int i = 0; i < (int)(sizeof(numbers) / sizeof(numbers[0])); i++) {
    const char* text = mj_getPluginConfig(m, instance, numbers[i].key);
    if (parse_numbers(numbers[i].out, numbers[i].n, numbers[i].key, text, err, err_sz)) {
      return -1;
    }
  }
  if (parse_site(&cfg->tool_site[0], m, "leader_site",
                 mj_getPluginConfig(m, instance, "leader_site"), err, err_sz) ||
      parse_site(&cfg->tool_site[1], m, "follower_site",
                 mj_getPluginConfig(m, instance, "follower_site"), err, err_sz) ||
      parse_site(&cfg->grasp_site, m, "grasp_site",
                 mj_getPluginConfig(m, instance, "grasp_site"), err, err_sz)) {
    return -1;
  }
  return 0;
}

// Length of an instance's configuration bytes: NATTRIBUTE null-terminated strings.
static int attr_length(const mjModel* m, int instance) {
  const char* start = m->plugin_attr + m->plugin_attradr[instance];
  const char* c = start;
  for (int i = 0; i < NATTRIBUTE; i++) {
    c += strlen(c) + 1;
  }
  return (int)(c - start);
}

// (Re)read the configuration if m is not the model the cache was read from.
static int refresh(dl_cache* cache, const mjModel* m, int instance, char* err, int err_sz) {
  int len = attr_length(m, instance);
  const char* attr = m->plugin_attr + m->plugin_attradr[instance];
  if (cache->m == m && cache->attr_len == len && !memcmp(cache->attr, attr, len)) {
    return 0;
  }
  if (read_config(&cache->cfg, m, instance, err, err_sz)) {
    cache->m = NULL;
    return -1;
  }
  char* copy = (char*)realloc(cache->attr, len);
  if (!copy) {
    snprintf(err, err_sz, "out of memory");
    cache->m = NULL;
    return -1;
  }
  memcpy(copy, attr, len);
  cache->attr = copy;
  cache->attr_len = len;
  cache->m = m;
  return 0;
}

static int law_nstate(const mjModel* m, int instance) {
  return DL_SETPOINT_SIZE;
}

static int law_init(const mjModel* m, mjData* d, int instance) {
  char err[512];
  dl_cache* cache = (dl_cache*)calloc(1, sizeof(dl_cache));
  if (!cache) {
    mju_warning(PLUGIN_NAME ": out of memory");
    return -1;
  }
  if (refresh(cache, m, instance, err, sizeof(err))) {
    mju_warning(PLUGIN_NAME ": %s", err);
    free(cache->attr);
    free(cache);
    return -1;
  }
  d->plugin_data[instance] = (uintptr_t)cache;
  return 0;
}

static void law_destroy(mjData* d, int instance) {
  dl_cache* cache = (dl_cache*)d->plugin_data[instance];
  if (cache) {
    free(cache->attr);
    free(cache);
  }
  d->plugin_data[instance] = 0;
}

static void law_copy(mjData* dest, const mjModel* m, const mjData* src, int instance) {
  law_init(m, dest, instance);
}

static void law_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                      int instance) {
  char err[512];
  dl_cache* cache = (dl_cache*)plugin_data;
  if (cache && !refresh(cache, m, instance, err, sizeof(err))) {
    mju_copy(plugin_state, cache->cfg.setpoint, DL_SETPOINT_SIZE);
  } else {
    mju_zero(plugin_state, DL_SETPOINT_SIZE);
  }
}

static void law_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  char err[512];
  dl_cache* cache = (dl_cache*)d->plugin_data[instance];
  if (!cache || refresh(cache, m, instance, err, sizeof(err))) {
    return;  // init refused this configuration; nothing is written
  }
  const dl_config* cfg = &cache->cfg;
  int nv = m->nv;
  mj_markStack(d);
  mjtNum* J = mj_stackAllocNum(d, 12 * nv);
  mjtNum* tau = mj_stackAllocNum(d, nv);
  dl_state s;
  dl_setpoint sp;
  mjtNum W[2][6];
  dl_measure(&s, J, m, d, cfg->tool_site, cfg->grasp_site, &cfg->gains);
  dl_setpoint_unpack(&sp, d->plugin_state + m->plugin_stateadr[instance]);
  dl_law(W, &s, &sp, &cfg->gains);
  dl_joint_torque(tau, J, W, d->qvel, nv, cfg->gains.joint_power_injection);
  for (int a = 0; a < m->nactuator; a++) {
    if (m->actuator_plugin[a] != instance || m->actuator_trntype[a] != mjTRN_JOINT) {
      continue;
    }
    int dof = m->jnt_dofadr[m->actuator_trnid[2*a]];
    d->actuator_force[m->actuator_outadr[a]] = tau[dof];
  }
  mj_freeStack(d);
}

mjPLUGIN_LIB_INIT(dualarm_law) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = PLUGIN_NAME;
  plugin.capabilityflags = mjPLUGIN_ACTUATOR;
  plugin.nattribute = NATTRIBUTE;
  plugin.attributes = kAttributes;
  plugin.nstate = law_nstate;
  plugin.init = law_init;
  plugin.destroy = law_destroy;
  plugin.copy = law_copy;
  plugin.reset = law_reset;
  plugin.compute = law_compute;
  mjp_registerPlugin(&plugin);
}
