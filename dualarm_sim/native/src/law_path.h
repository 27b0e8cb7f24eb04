// A moving reference (THEORY section 7): the load frame's minimum-jerk path through
// waypoints, and a segment setpoint carried along it.
//
// Exactly controllers/references.py LoadPath._state_scalar and References.moving (the Python
// reference): between waypoints j and j+1 each coordinate follows
// x_j + (x_j+1 - x_j) s(tau), s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t_j)/(t_j+1 - t_j)
// clamped to [0, 1] (before the first waypoint the path is at its start, after the last at
// rest); the load frame is p_L = centre + offset(t), R_L = exp(theta(t) [axis]x) (Rodrigues).
// A setpoint moves rigidly with it: p_id = p_L + R_L (p_id,seg - centre), R_id = R_L R_id,seg,
// F_d rotated by R_L per part (force, torque).
#ifndef DUALARM_LAW_PATH_H_
#define DUALARM_LAW_PATH_H_

#include <mujoco/mujoco.h>

#include "law_core.h"

#define DL_PATH_MAX 1024  // waypoints (including the start at t = 0)

typedef struct {
  int n;                            // waypoints, >= 2; 0 = no path
  mjtNum times[DL_PATH_MAX];        // [s], strictly increasing, first 0
  mjtNum offsets[DL_PATH_MAX][3];   // [m] load-frame offsets from centre (world), first 0
  mjtNum angles[DL_PATH_MAX];       // [rad] rotation about axis, first 0
  mjtNum axis[3];                   // unit world axis
  mjtNum centre[3];                 // [m] load-frame origin at t = 0
  mjtNum K[9], K2[9];               // [axis]x and its square (row-major)
} dl_path;

// Fill K, K2 from axis (after axis is set).
void dl_path_prepare(dl_path* path);

// Load frame at time t [s]: position p_L [m] (3), rotation R_L (3x3 row-major).
void dl_path_state(mjtNum p_L[3], mjtNum R_L[9], const dl_path* path, mjtNum t);

// Load frame's velocity at time t [s]: linear v_L [m/s] (3), angular w_L [rad/s] (3), the
// derivatives of dl_path_state (LoadPath.state's v_L, w_L); zero outside the waypoints.
void dl_path_rates(mjtNum v_L[3], mjtNum w_L[3], const dl_path* path, mjtNum t);

// The segment setpoint sp carried by the path to time t [s], in place.
void dl_path_move(dl_setpoint* sp, const dl_path* path, mjtNum t);

#endif  // DUALARM_LAW_PATH_H_
