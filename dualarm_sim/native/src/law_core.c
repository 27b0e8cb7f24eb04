// The control laws of THEORY section 3: see law_core.h.
#include "law_core.h"

// Axial vector of the skew part of a 3x3 matrix: 1/2 [S32-S23, S13-S31, S21-S12]
// (rotation.py vee).
static void vee(mjtNum v[3], const mjtNum S[9]) {
  v[0] = 0.5 * (S[7] - S[5]);
  v[1] = 0.5 * (S[2] - S[6]);
  v[2] = 0.5 * (S[3] - S[1]);
}

// A B^T for row-major 3x3 matrices.
static void mul_abt(mjtNum C[9], const mjtNum A[9], const mjtNum B[9]) {
  for (int i = 0; i < 3; i++) {
    for (int j = 0; j < 3; j++) {
      C[3*i+j] = A[3*i] * B[3*j] + A[3*i+1] * B[3*j+1] + A[3*i+2] * B[3*j+2];
    }
  }
}

void dl_setpoint_unpack(dl_setpoint* sp, const mjtNum* flat) {
  mju_copy(sp->p_d[0], flat, 3);
  mju_copy(sp->R_d[0], flat + 3, 9);
  mju_copy(sp->p_d[1], flat + 12, 3);
  mju_copy(sp->R_d[1], flat + 15, 9);
  mju_copy(sp->F_d, flat + 24, 6);
}

void dl_spring_wrench(mjtNum F_s[6], const mjtNum p_G[3], const mjtNum R_G[9],
                      const mjtNum p_2[3], const mjtNum R_2[9], mjtNum ks, mjtNum kr) {
  mjtNum S[9], v[3];
  for (int i = 0; i < 3; i++) {
    F_s[i] = ks * (p_G[i] - p_2[i]);
  }
  mul_abt(S, R_G, R_2);
  vee(v, S);
  for (int i = 0; i < 3; i++) {
    F_s[3+i] = kr * v[i];
  }
}

// laws.py pd_wrench for one arm: [Kp (p_d - p) - Kv v ; -kp_rot vee(R R_d^T) - kv_rot w].
static void pd_wrench(mjtNum W[6], const mjtNum p[3], const mjtNum R[9], const mjtNum xdot[6],
                      const mjtNum p_d[3], const mjtNum R_d[9], const dl_gains* g) {
  mjtNum S[9], v[3];
  mul_abt(S, R, R_d);
  vee(v, S);
  for (int i = 0; i < 3; i++) {
    W[i] = g->kp[i] * (p_d[i] - p[i]) - g->kv[i] * xdot[i];
    W[3+i] = -g->kp_rot * v[i] - g->kv_rot * xdot[3+i];
  }
}

void dl_law(mjtNum W[2][6], const dl_state* s, const dl_setpoint* sp, const dl_gains* g) {
  pd_wrench(W[0], s->p[0], s->R[0], s->xdot[0], sp->p_d[0], sp->R_d[0], g);
  if (g->strategy == DL_PP) {
    pd_wrench(W[1], s->p[1], s->R[1], s->xdot[1], sp->p_d[1], sp->R_d[1], g);
    return;
  }
  // PF follower, paper (4.47): W = Kf (F_d - F_c), F_c = -F_s; optional damping -D_f xdot_2.
  for (int i = 0; i < 6; i++) {
    W[1][i] = g->kf[i] * (sp->F_d[i] - (-s->F_s[i]));
  }
  if (g->follower_kv != 0 || g->follower_kv_rot != 0) {
    for (int i = 0; i < 3; i++) {
      W[1][i] -= g->follower_kv * s->xdot[1][i];
      W[1][3+i] -= g->follower_kv_rot * s->xdot[1][3+i];
    }
  }
}

void dl_measure(dl_state* s, mjtNum* J, const mjModel* m, const mjData* d,
                const int tool_site[2], int grasp_site, const dl_gains* g) {
  int nv = m->nv;
  for (int a = 0; a < 2; a++) {
    int site = tool_site[a];
    mjtNum* Ja = J + 6*nv*a;
    mj_jacSite(m, d, Ja, Ja + 3*nv, site);
    mju_copy3(s->p[a], d->site_xpos + 3*site);
    mju_copy(s->R[a], d->site_xmat + 9*site, 9);
    mju_mulMatVec(s->xdot[a], Ja, d->qvel, 6, nv);
  }
  mju_copy3(s->p_G, d->site_xpos + 3*grasp_site);
  mju_copy(s->R_G, d->site_xmat + 9*grasp_site, 9);
  dl_spring_wrench(s->F_s, s->p_G, s->R_G, s->p[1], s->R[1], g->ks, g->kr);
}

void dl_joint_torque(mjtNum* tau, const mjtNum* J, const mjtNum W[2][6], const mjtNum* qvel,
                     int nv, mjtNum injection) {
  for (int j = 0; j < nv; j++) {
    mjtNum t = 0;
    for (int a = 0; a < 2; a++) {
      for (int i = 0; i < 6; i++) {
        t += J[6*nv*a + nv*i + j] * W[a][i];
      }
    }
    tau[j] = injection != 0 ? t + injection * qvel[j] : t;
  }
}
