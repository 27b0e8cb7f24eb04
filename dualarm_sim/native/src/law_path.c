// Moving references along a load path: see law_path.h.
#include "law_path.h"

#include <math.h>

void dl_path_prepare(dl_path* path) {
  const mjtNum* w = path->axis;
  mjtNum K[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  mju_copy(path->K, K, 9);
  mju_mulMatMat(path->K2, K, K, 3, 3, 3);
}

// The segment j of time t (the last waypoint at or before t, bisect_right - 1, clamped to a
// segment), its duration T [s] and the clamped phase tau in [0, 1].
static int locate(const dl_path* path, mjtNum t, mjtNum* T, mjtNum* tau) {
  int lo = 0, hi = path->n;  // first index with times[i] > t, by bisection
  while (lo < hi) {
    int mid = (lo + hi) / 2;
    if (t < path->times[mid]) hi = mid; else lo = mid + 1;
  }
  int j = lo - 1;
  if (j < 0) j = 0;
  if (j > path->n - 2) j = path->n - 2;
  *T = path->times[j + 1] - path->times[j];
  mjtNum x = (t - path->times[j]) / *T;
  *tau = x < 0 ? 0 : (x > 1 ? 1 : x);
  return j;
}

void dl_path_state(mjtNum p_L[3], mjtNum R_L[9], const dl_path* path, mjtNum t) {
  mjtNum T, tau;
  int j = locate(path, t, &T, &tau);
  mjtNum s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
  mjtNum theta = path->angles[j] + (path->angles[j + 1] - path->angles[j]) * s;
  mjtNum sn = sin(theta), c1 = 1.0 - cos(theta);
  for (int i = 0; i < 9; i++) {
    R_L[i] = (i % 4 == 0 ? 1.0 : 0.0) + sn * path->K[i] + c1 * path->K2[i];
  }
  for (int i = 0; i < 3; i++) {
    mjtNum d_off = path->offsets[j + 1][i] - path->offsets[j][i];
    p_L[i] = path->centre[i] + path->offsets[j][i] + d_off * s;
  }
}

void dl_path_rates(mjtNum v_L[3], mjtNum w_L[3], const dl_path* path, mjtNum t) {
  mjtNum T, tau;
  int j = locate(path, t, &T, &tau);
  mjtNum sdot = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / T;  // ds/dt [1/s]
  mjtNum d_ang = path->angles[j + 1] - path->angles[j];
  for (int i = 0; i < 3; i++) {
    v_L[i] = (path->offsets[j + 1][i] - path->offsets[j][i]) * sdot;
    w_L[i] = path->axis[i] * (d_ang * sdot);
  }
}

void dl_path_move(dl_setpoint* sp, const dl_path* path, mjtNum t) {
  mjtNum p_L[3], R_L[9], r[3], v[3], R[9];
  dl_path_state(p_L, R_L, path, t);
  for (int a = 0; a < 2; a++) {
    mju_sub3(r, sp->p_d[a], path->centre);
    mju_mulMatVec3(v, R_L, r);
    mju_add3(sp->p_d[a], p_L, v);
    mju_mulMatMat(R, R_L, sp->R_d[a], 3, 3, 3);
    mju_copy(sp->R_d[a], R, 9);
  }
  for (int part = 0; part < 2; part++) {
    mju_mulMatVec3(v, R_L, sp->F_d + 3 * part);
    mju_copy3(sp->F_d + 3 * part, v);
  }
}
