// The law plugin instance's parsed configuration (law_plugin.c read_config), shared with the
// monitor sensor plugin (monitor_plugin.c), which books the same law against the same
// numbers: one source, read once per mjData and model (the law's cache in plugin_data).
#ifndef DUALARM_LAW_CONFIG_H_
#define DUALARM_LAW_CONFIG_H_

#include <stdint.h>

#include <mujoco/mujoco.h>

#include "law_core.h"
#include "law_path.h"

#define DL_LAW_PLUGIN_NAME "dualarm.law"

typedef struct {
  dl_gains gains;
  int tool_site[2], grasp_site;
  mjtNum setpoint[DL_SETPOINT_SIZE];
  // digital controller (sampled mode)
  int sampled, period, delay, sensor_delay, noisy;
  int external;  // follower_wrench = "external": W_2 is read from the state, not the law
  mjtNum sensor_std[6], sensor_alpha;
  uint64_t seed;
  // plugin_state layout (offsets from the instance's address)
  int nv, nqueue, nstate;
  int o_k, o_flag, o_held, o_qhead, o_qcount, o_queue, o_primed, o_y, o_fhead, o_fifo, o_n;
  int o_seen;  // sampled: the wrench the law acted on at the latest sample (6)
  int o_follow;  // with a path: follow it (1) or take the setpoint as given (0); last
  dl_path path;  // path.n = 0: no path
} dl_config;

// The configuration of law instance `instance` as read for model m into d's plugin data (the
// law's own cache, re-read if m changed), or NULL if that instance refused its configuration.
const dl_config* dl_law_config(const mjModel* m, mjData* d, int instance);

#endif  // DUALARM_LAW_CONFIG_H_
