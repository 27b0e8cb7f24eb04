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
// Optional, for a digital controller (controllers/execution.py SampledStepper and
// controllers/sensing.py SensorPipeline, the same semantics): mode ("continuous" | "sampled"),
// period_steps (>= 1), delay_steps (>= 0), sensor_std (6: noise std per wrench component),
// sensor_alpha (filter gain in (0, 1]; 1 = off), sensor_delay (samples >= 0), seed (uint64).
//
// follower_wrench ("law" | "external"): "external" takes the follower's tool wrench W_2 from
// the state (6 numbers after the setpoint, written from outside, e.g. by a learned policy).
//
// Optional moving references (law_path.h, controllers/references.py LoadPath): path_times
// (m >= 2 numbers, the first 0, strictly increasing), path_offsets (3 m), path_angles (m),
// path_axis (3, unit), path_centre (3); all or none. With a path the law acts on the state's
// (segment) setpoint carried by the path to each forward pass's d->time (every RK4 stage; in
// sampled mode the sample instant's), unless the state's last number (follow, 1 on reset) is
// 0: then the setpoint is taken as given (a fixed target, e.g. linearize's rest target).
//
// State (plugin_state, so mj_getState/mj_setState carry the whole closed loop): the active
// setpoint (30), set to the configured one on every reset (the Python runner rewrites it at
// step boundaries); the external follower wrench (6, zero on reset) if configured; in sampled mode also the step counter, the held torque (nv), the output
// delay queue, the sensor chain (filter output, FIFO, sample counter of the noise) and the
// wrench the law acted on at the latest sample (6); with a path, last, the follow flag (1).
//
// The parsed configuration is cached per mjData, keyed by the model pointer AND the bytes of
// the instance's configuration, so one mjData stepping several models (rollout model lists)
// re-reads the configuration of the model it is given.
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mjplugin.h>
#include <mujoco/mujoco.h>

#include "law_config.h"
#include "law_core.h"
#include "law_path.h"
#include "noise.h"

#define PLUGIN_NAME DL_LAW_PLUGIN_NAME

static const char* const kAttributes[] = {
  "strategy", "kp", "kv", "kp_rot", "kv_rot", "kf", "follower_kv", "follower_kv_rot",
  "joint_power_injection", "ks", "kr", "leader_site", "follower_site", "grasp_site",
  "setpoint", "mode", "period_steps", "delay_steps", "sensor_std", "sensor_alpha",
  "sensor_delay", "seed", "follower_wrench", "path_times", "path_offsets", "path_angles",
  "path_axis", "path_centre",
};
#define NOISE_STREAM 1  // controllers/sensing.py NOISE_STREAM
#define NATTRIBUTE ((int)(sizeof(kAttributes) / sizeof(kAttributes[0])))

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

// A whole number in [lo, hi] from a config value; empty = fallback.
static int parse_int(int* out, const char* key, const char* text, int lo, int hi, int fallback,
                     char* err, int err_sz) {
  if (!text || !*text) {
    *out = fallback;
    return 0;
  }
  mjtNum v;
  if (parse_numbers(&v, 1, key, text, err, err_sz)) return -1;
  if (v != (int)v || v < lo || v > hi) {
    snprintf(err, err_sz, "config '%s' must be a whole number in [%d, %d], got '%s'", key, lo,
             hi, text);
    return -1;
  }
  *out = (int)v;
  return 0;
}

// Up to max numbers from a config value into out, their count into *n (0 for empty text).
static int parse_list(mjtNum* out, int max, int* n, const char* key, const char* text,
                      char* err, int err_sz) {
  const char* c = text ? text : "";
  *n = 0;
  for (;;) {
    while (*c == ' ' || *c == '\t' || *c == '\n') c++;
    if (!*c) return 0;
    char* end;
    errno = 0;
    double v = strtod(c, &end);
    if (end == c || errno || !isfinite(v)) {
      snprintf(err, err_sz, "config '%s' must hold finite numbers, got '%s'", key, text);
      return -1;
    }
    if (*n == max) {
      snprintf(err, err_sz, "config '%s' holds more than %d numbers", key, max);
      return -1;
    }
    out[(*n)++] = v;
    c = end;
  }
}

// The optional load path (path_* keys): all or none, validated like LoadPath's inputs.
static int read_path(dl_path* path, const mjModel* m, int instance, char* err, int err_sz) {
  static const char* const keys[] = {"path_times", "path_offsets", "path_angles", "path_axis",
                                     "path_centre"};
  const char* text[5];
  int given = 0;
  for (int i = 0; i < 5; i++) {
    text[i] = mj_getPluginConfig(m, instance, keys[i]);
    given += text[i] && *text[i];
  }
  path->n = 0;
  if (!given) return 0;
  if (given != 5) {
    snprintf(err, err_sz, "config 'path_times', 'path_offsets', 'path_angles', 'path_axis', "
             "'path_centre' must be given all or none");
    return -1;
  }
  int n, n_off, n_ang;
  if (parse_list(path->times, DL_PATH_MAX, &n, keys[0], text[0], err, err_sz) ||
      parse_list(&path->offsets[0][0], 3 * DL_PATH_MAX, &n_off, keys[1], text[1], err,
                 err_sz) ||
      parse_list(path->angles, DL_PATH_MAX, &n_ang, keys[2], text[2], err, err_sz) ||
      parse_numbers(path->axis, 3, keys[3], text[3], err, err_sz) ||
      parse_numbers(path->centre, 3, keys[4], text[4], err, err_sz)) {
    return -1;
  }
  if (n < 2 || path->times[0] != 0) {
    snprintf(err, err_sz, "config 'path_times' must hold 2 to %d times starting at 0, got '%s'",
             DL_PATH_MAX, text[0]);
    return -1;
  }
  for (int i = 1; i < n; i++) {
    if (!(path->times[i] > path->times[i - 1])) {
      snprintf(err, err_sz, "config 'path_times' must be strictly increasing, got '%s'",
               text[0]);
      return -1;
    }
  }
  if (n_off != 3 * n || n_ang != n) {
    snprintf(err, err_sz, "config 'path_offsets' must hold 3 x %d and 'path_angles' %d "
             "numbers (one per path time), got %d and %d", n, n, n_off, n_ang);
    return -1;
  }
  mjtNum norm = mju_norm3(path->axis);
  if (!isfinite(norm) || fabs(norm - 1) > 1e-12) {  // written normalised (build.load_path)
    snprintf(err, err_sz, "config 'path_axis' must be a unit vector, got '%s'", text[3]);
    return -1;
  }
  path->n = n;
  dl_path_prepare(path);
  return 0;
}

static int read_sampled(dl_config* cfg, const mjModel* m, int instance, char* err, int err_sz) {
  const char* mode = mj_getPluginConfig(m, instance, "mode");
  if (!mode || !*mode || !strcmp(mode, "continuous")) {
    cfg->sampled = 0;
  } else if (!strcmp(mode, "sampled")) {
    cfg->sampled = 1;
  } else {
    snprintf(err, err_sz, "config 'mode' must be 'continuous' or 'sampled', got '%s'", mode);
    return -1;
  }
  if (parse_int(&cfg->period, "period_steps", mj_getPluginConfig(m, instance, "period_steps"),
                1, 1000000, 1, err, err_sz) ||
      parse_int(&cfg->delay, "delay_steps", mj_getPluginConfig(m, instance, "delay_steps"), 0,
                1000000, 0, err, err_sz) ||
      parse_int(&cfg->sensor_delay, "sensor_delay",
                mj_getPluginConfig(m, instance, "sensor_delay"), 0, 100000, 0, err, err_sz)) {
    return -1;
  }
  const char* std = mj_getPluginConfig(m, instance, "sensor_std");
  if (std && *std) {
    if (parse_numbers(cfg->sensor_std, 6, "sensor_std", std, err, err_sz)) return -1;
  } else {
    mju_zero(cfg->sensor_std, 6);
  }
  cfg->noisy = 0;
  for (int i = 0; i < 6; i++) {
    if (cfg->sensor_std[i] < 0) {
      snprintf(err, err_sz, "config 'sensor_std' must be >= 0, got '%s'", std);
      return -1;
    }
    cfg->noisy |= cfg->sensor_std[i] > 0;
  }
  const char* alpha = mj_getPluginConfig(m, instance, "sensor_alpha");
  cfg->sensor_alpha = 1;
  if (alpha && *alpha) {
    if (parse_numbers(&cfg->sensor_alpha, 1, "sensor_alpha", alpha, err, err_sz)) return -1;
    if (!(cfg->sensor_alpha > 0 && cfg->sensor_alpha <= 1)) {
      snprintf(err, err_sz, "config 'sensor_alpha' must be in (0, 1], got '%s'", alpha);
      return -1;
    }
  }
  const char* seed = mj_getPluginConfig(m, instance, "seed");
  cfg->seed = 0;
  if (seed && *seed) {
    char* end;
    errno = 0;
    unsigned long long v = strtoull(seed, &end, 10);
    if (end == seed || *end || errno || seed[0] == '-') {
      snprintf(err, err_sz, "config 'seed' must be an unsigned 64-bit integer, got '%s'", seed);
      return -1;
    }
    cfg->seed = (uint64_t)v;
  }
  // plugin_state layout
  const char* follower = mj_getPluginConfig(m, instance, "follower_wrench");
  if (!follower || !*follower || !strcmp(follower, "law")) {
    cfg->external = 0;
  } else if (!strcmp(follower, "external")) {
    cfg->external = 1;
  } else {
    snprintf(err, err_sz, "config 'follower_wrench' must be 'law' or 'external', got '%s'",
             follower);
    return -1;
  }
  if (read_path(&cfg->path, m, instance, err, err_sz)) return -1;
  int nv = cfg->nv = m->nv, o = DL_SETPOINT_SIZE + 6 * cfg->external;
  cfg->nqueue = cfg->delay / cfg->period + 2;  // entries alive at once, + one being added
  cfg->o_follow = -1;
  if (!cfg->sampled) {
    if (cfg->path.n) cfg->o_follow = o++;
    cfg->nstate = o;
    return 0;
  }
  cfg->o_k = o++;
  cfg->o_flag = o++;
  cfg->o_held = o; o += nv;
  cfg->o_qhead = o++;
  cfg->o_qcount = o++;
  cfg->o_queue = o; o += cfg->nqueue * (1 + nv);
  cfg->o_primed = o++;
  cfg->o_y = o; o += 6;
  cfg->o_fhead = o++;
  cfg->o_fifo = o; o += 6 * cfg->sensor_delay;
  cfg->o_n = o++;
  cfg->o_seen = o; o += 6;  // Python finds it at nstate - 6 (- 1 with a path)
  if (cfg->path.n) cfg->o_follow = o++;
  cfg->nstate = o;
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
  return read_sampled(cfg, m, instance, err, err_sz);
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

const dl_config* dl_law_config(const mjModel* m, mjData* d, int instance) {
  char err[512];
  dl_cache* cache = (dl_cache*)d->plugin_data[instance];
  return cache && !refresh(cache, m, instance, err, sizeof(err)) ? &cache->cfg : NULL;
}

static int law_nstate(const mjModel* m, int instance) {
  char err[512];
  static _Thread_local dl_config cfg;  // large (the path): not on the stack
  // a bad configuration is reported by init (which then fails the compile)
  return read_config(&cfg, m, instance, err, sizeof(err)) ? DL_SETPOINT_SIZE : cfg.nstate;
}

// Zero everything after the setpoint: the external wrench and the digital controller's
// memory (the next step is step 0 again); a path is followed again.
static void reset_sampled(const dl_config* cfg, mjtNum* st) {
  mju_zero(st + DL_SETPOINT_SIZE, cfg->nstate - DL_SETPOINT_SIZE);
  if (cfg->o_follow >= 0) st[cfg->o_follow] = 1;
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
  // mj_copyData gives dest back its own plugin_data before this call: keep that cache (it
  // re-reads the configuration when the model changes, refresh); allocating one here each
  // time leaked ~40 KB per copy. Allocate only if dest has none or holds src's pointer.
  if (!dest->plugin_data[instance] || dest->plugin_data[instance] == src->plugin_data[instance]) {
    law_init(m, dest, instance);
  }
}

static void law_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                      int instance) {
  char err[512];
  dl_cache* cache = (dl_cache*)plugin_data;
  if (cache && !refresh(cache, m, instance, err, sizeof(err))) {
    mju_copy(plugin_state, cache->cfg.setpoint, DL_SETPOINT_SIZE);
    reset_sampled(&cache->cfg, plugin_state);
  } else {
    mju_zero(plugin_state, m->plugin_statenum[instance]);
  }
}

// The sensor chain on one sample (sensing.py SensorPipeline.__call__): noise, filter, FIFO.
static void sense(const dl_config* cfg, mjtNum* st, mjtNum F[6]) {
  mjtNum* y = st + cfg->o_y;
  mjtNum* fifo = st + cfg->o_fifo;
  int dsens = cfg->sensor_delay;
  if (!st[cfg->o_primed]) {  // priming: at rest before t = 0
    st[cfg->o_primed] = 1;
    mju_copy(y, F, 6);
    for (int i = 0; i < dsens; i++) mju_copy(fifo + 6*i, F, 6);
    st[cfg->o_fhead] = 0;
  }
  mjtNum x[6];
  mju_copy(x, F, 6);
  if (cfg->noisy) {
    double z[6];
    dl_gaussian6(z, cfg->seed, NOISE_STREAM, (uint64_t)st[cfg->o_n]);
    for (int i = 0; i < 6; i++) x[i] = F[i] + cfg->sensor_std[i] * z[i];
  }
  if (cfg->sensor_alpha == 1) {
    mju_copy(y, x, 6);
  } else {
    for (int i = 0; i < 6; i++) y[i] = y[i] + cfg->sensor_alpha * (x[i] - y[i]);
  }
  if (dsens) {
    int head = (int)st[cfg->o_fhead];
    mju_copy(F, fifo + 6*head, 6);
    mju_copy(fifo + 6*head, y, 6);
    st[cfg->o_fhead] = (head + 1) % dsens;
  } else {
    mju_copy(F, y, 6);
  }
  st[cfg->o_n] += 1;
}

// The law's joint torques at the current state for the instance's active setpoint.
static void law_torque(mjtNum* tau, const mjModel* m, mjData* d, const dl_config* cfg,
                       mjtNum* st, int sensed) {
  mj_markStack(d);
  mjtNum* J = mj_stackAllocNum(d, 12 * m->nv);
  dl_state s;
  dl_setpoint sp;
  mjtNum W[2][6];
  dl_measure(&s, J, m, d, cfg->tool_site, cfg->grasp_site, &cfg->gains);
  if (sensed) sense(cfg, st, s.F_s);
  if (cfg->sampled) mju_copy(st + cfg->o_seen, s.F_s, 6);  // logged as sensor_wrench_seen
  dl_setpoint_unpack(&sp, st);
  if (cfg->o_follow >= 0 && st[cfg->o_follow] != 0) {  // the segment setpoint, carried
    dl_path_move(&sp, &cfg->path, d->time);           // to this forward pass's time
  }
  dl_law(W, &s, &sp, &cfg->gains);
  if (cfg->external) {  // an outside follower wrench (a policy), right after the setpoint
    mju_copy(W[1], st + DL_SETPOINT_SIZE, 6);
  }
  dl_joint_torque(tau, J, W, d->qvel, m->nv, cfg->gains.joint_power_injection);
  mj_freeStack(d);
}

// Sampled mode, once per physics step (the step's first forward pass, at the pre-step
// state): SampledStepper._sample. The output queue is a ring of (due step, tau) entries.
static void sample(const dl_config* cfg, const mjModel* m, mjData* d, mjtNum* st) {
  int nv = m->nv, k = (int)st[cfg->o_k];
  int width = 1 + nv;
  mjtNum* queue = st + cfg->o_queue;
  if (k % cfg->period == 0) {
    if (k == 0) {
      st[cfg->o_qhead] = st[cfg->o_qcount] = 0;
      st[cfg->o_primed] = 0;
      st[cfg->o_n] = 0;
    }
    int head = (int)st[cfg->o_qhead], count = (int)st[cfg->o_qcount];
    mjtNum* slot = queue + width * ((head + count) % cfg->nqueue);
    int sensed = cfg->noisy || cfg->sensor_alpha != 1 || cfg->sensor_delay;
    law_torque(slot + 1, m, d, cfg, st, sensed);
    slot[0] = k + cfg->delay;
    if (k == 0) mju_copy(st + cfg->o_held, slot + 1, nv);  // primed history for t < delay
    st[cfg->o_qcount] = count + 1;
  }
  while (st[cfg->o_qcount] > 0) {
    int head = (int)st[cfg->o_qhead];
    mjtNum* slot = queue + width * head;
    if (slot[0] > k) break;
    mju_copy(st + cfg->o_held, slot + 1, nv);
    st[cfg->o_qhead] = (head + 1) % cfg->nqueue;
    st[cfg->o_qcount] -= 1;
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
  mjtNum* st = d->plugin_state + m->plugin_stateadr[instance];
  mj_markStack(d);
  mjtNum* tau = mj_stackAllocNum(d, nv);
  if (!cfg->sampled) {
    law_torque(tau, m, d, cfg, st, 0);
  } else {
    if (!st[cfg->o_flag]) {  // first forward pass of this step
      st[cfg->o_flag] = 1;
      sample(cfg, m, d, st);
    }
    mju_copy(tau, st + cfg->o_held, nv);
  }
  for (int a = 0; a < m->nactuator; a++) {
    if (m->actuator_plugin[a] != instance || m->actuator_trntype[a] != mjTRN_JOINT) {
      continue;
    }
    int dof = m->jnt_dofadr[m->actuator_trnid[2*a]];
    d->actuator_force[m->actuator_outadr[a]] = tau[dof];
  }
  mj_freeStack(d);
}

// End of a physics step: the next forward pass belongs to step k + 1.
static void law_advance(const mjModel* m, mjData* d, int instance) {
  char err[512];
  dl_cache* cache = (dl_cache*)d->plugin_data[instance];
  if (!cache || refresh(cache, m, instance, err, sizeof(err)) || !cache->cfg.sampled) {
    return;
  }
  mjtNum* st = d->plugin_state + m->plugin_stateadr[instance];
  st[cache->cfg.o_k] += 1;
  st[cache->cfg.o_flag] = 0;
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
  plugin.advance = law_advance;
  mjp_registerPlugin(&plugin);
}
