// The Lyapunov functions of THEORY section 4: see lyapunov.h.
#include "lyapunov.h"

// k_rot/2 tr(I - R_d^T R) = k_rot/2 (3 - sum R_d .* R) [J] (rotation.py orientation_potential).
// 3 - sum cancels: its rounding error, ~k_rot eps, dominates V's, and the stencils of dV/dt
// amplify it by ~1/h. The nine products are summed in numpy's order for nine contiguous
// numbers (pairwise over eight, then the ninth), so both monitors round alike.
static mjtNum orientation_potential(const mjtNum R[9], const mjtNum R_d[9], mjtNum k_rot) {
  mjtNum x[9];
  for (int i = 0; i < 9; i++) x[i] = R_d[i] * R[i];
  mjtNum dot = ((x[0] + x[1]) + (x[2] + x[3])) + ((x[4] + x[5]) + (x[6] + x[7])) + x[8];
  return 0.5 * k_rot * (3.0 - dot);
}

// -k_rot vee(R R_d^T) [N m] (rotation.py orientation_torque).
static void orientation_torque(mjtNum tau[3], const mjtNum R[9], const mjtNum R_d[9],
                               mjtNum k_rot) {
  mjtNum S[9];
  for (int i = 0; i < 3; i++) {
    for (int j = 0; j < 3; j++) {
      S[3*i+j] = R[3*i] * R_d[3*j] + R[3*i+1] * R_d[3*j+1] + R[3*i+2] * R_d[3*j+2];
    }
  }
  tau[0] = -k_rot * 0.5 * (S[7] - S[5]);
  tau[1] = -k_rot * 0.5 * (S[2] - S[6]);
  tau[2] = -k_rot * 0.5 * (S[3] - S[1]);
}

// 1/2 e^T Kp e + the orientation potential, e = p - p_d (lyapunov.py pd_potential).
static mjtNum pd_potential(const mjtNum p[3], const mjtNum R[9], const mjtNum p_d[3],
                           const mjtNum R_d[9], const dl_gains* g) {
  mjtNum U = 0;
  for (int i = 0; i < 3; i++) {
    mjtNum e = p[i] - p_d[i];
    U += e * g->kp[i] * e;
  }
  return 0.5 * U + orientation_potential(R, R_d, g->kp_rot);
}

// F* = kf/(1+kf) F_d, force part (3).
static void force_star(mjtNum F_star[3], const dl_gains* g, const mjtNum F_d[6]) {
  for (int i = 0; i < 3; i++) F_star[i] = g->kf[i] / (1.0 + g->kf[i]) * F_d[i];
}

void dl_kinetic_weights(mjtNum w[2], const dl_gains* g) {
  w[0] = w[1] = 1.0;
  if (g->strategy == DL_PF) {
    mjtNum kf = 0;
    for (int i = 0; i < 6; i++) kf += g->kf[i];
    w[1] = 1.0 / (1.0 + kf / 6.0);
  }
}

mjtNum dl_potential(const dl_gains* g, const mjtNum p_G_home[3], const dl_state* s,
                    const dl_setpoint* sp) {
  mjtNum U = pd_potential(s->p[0], s->R[0], sp->p_d[0], sp->R_d[0], g);
  mjtNum U_rot_spring = orientation_potential(s->R_G, s->R[1], g->kr);
  mjtNum d[3];
  for (int i = 0; i < 3; i++) d[i] = s->p_G[i] - s->p[1][i];
  if (g->strategy == DL_PF) {
    mjtNum F_star[3], sq = 0, work = 0;
    force_star(F_star, g, sp->F_d);
    for (int i = 0; i < 3; i++) {
      mjtNum w_minus_s = -d[i] - F_star[i] / g->ks;  // w - s*, with w = -d
      sq += w_minus_s * w_minus_s;
      work += F_star[i] * (s->p_G[i] - p_G_home[i]);
    }
    return U + 0.5 * g->ks * sq + U_rot_spring - work;
  }
  U += pd_potential(s->p[1], s->R[1], sp->p_d[1], sp->R_d[1], g);
  return U + 0.5 * g->ks * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) + U_rot_spring;
}

mjtNum dl_spring_energy(const dl_gains* g, const dl_state* s) {
  mjtNum sq = 0;
  for (int i = 0; i < 3; i++) {
    mjtNum d = s->p_G[i] - s->p[1][i];
    sq += d * d;
  }
  return 0.5 * g->ks * sq + orientation_potential(s->R_G, s->R[1], g->kr);
}

mjtNum dl_predicted_dissipation(const dl_gains* g, const mjtNum xdot[2][6]) {
  mjtNum per_arm[2];
  for (int a = 0; a < 2; a++) {
    per_arm[a] = 0;
    for (int i = 0; i < 3; i++) {
      per_arm[a] += g->kv[i] * xdot[a][i] * xdot[a][i];
      per_arm[a] += g->kv_rot * xdot[a][3+i] * xdot[a][3+i];
    }
  }
  return g->strategy == DL_PF ? -per_arm[0] : -(per_arm[0] + per_arm[1]);
}

void dl_reference_rates(mjtNum twists[2][6], mjtNum F_d_dot[6], const dl_path* path,
                        const dl_setpoint* moved, mjtNum t) {
  mjtNum p_L[3], R_L[9], v_L[3], w_L[3], lever[3], c[3];
  dl_path_state(p_L, R_L, path, t);
  dl_path_rates(v_L, w_L, path, t);
  for (int a = 0; a < 2; a++) {
    mju_sub3(lever, moved->p_d[a], p_L);
    mju_cross(c, w_L, lever);
    for (int i = 0; i < 3; i++) {
      twists[a][i] = v_L[i] + c[i];
      twists[a][3+i] = w_L[i];
    }
  }
  mju_cross(F_d_dot, w_L, moved->F_d);
  mju_cross(F_d_dot + 3, w_L, moved->F_d + 3);
}

mjtNum dl_reference_power(const dl_gains* g, const mjtNum p_G_home[3], const dl_state* s,
                          const dl_setpoint* sp, const mjtNum twists[2][6],
                          const mjtNum F_d_dot[6]) {
  int arms = g->strategy == DL_PF ? 1 : 2;  // the position-controlled arms
  mjtNum P = 0;
  for (int a = 0; a < arms; a++) {
    mjtNum torque[3];
    orientation_torque(torque, s->R[a], sp->R_d[a], g->kp_rot);
    for (int i = 0; i < 3; i++) {
      P += g->kp[i] * (sp->p_d[a][i] - s->p[a][i]) * twists[a][i];
      P += torque[i] * twists[a][3+i];
    }
  }
  if (g->strategy == DL_PF) {  // V's explicit dependence on F_d through F* and s*
    mjtNum F_star[3], F_star_dot[3];
    force_star(F_star, g, sp->F_d);
    force_star(F_star_dot, g, F_d_dot);
    for (int i = 0; i < 3; i++) {
      mjtNum d = s->p_G[i] - s->p[1][i];
      mjtNum lever = -d - F_star[i] / g->ks + s->p_G[i] - p_G_home[i];
      P -= F_star_dot[i] * lever;
    }
  }
  return P;
}
