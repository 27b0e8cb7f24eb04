// The Lyapunov functions of THEORY section 4 and their known power terms, as plain C on one
// measured state: exactly dualarm_sim/monitor/lyapunov.py (the Python reference), which the
// monitor sensor plugin (monitor_plugin.c) evaluates inside the step.
//
// PP (paper (4.44)): V = sum_i 1/2 xd_i^T Lambda_i xd_i + 1/2 e_i^T Kp e_i + 1/2 d^T Ks d.
// PF (paper (4.55), physical spring): V = 1/2 xd1^T Lambda_1 xd1 + 1/2 e1^T Kp e1
//   + 1/(1+kf) 1/2 xd2^T Lambda_2 xd2 + 1/2 (w - s*)^T Ks (w - s*) - F*^T (p_G - p_G,home),
//   F* = kf/(1+kf) F_d, s* = Ks^-1 F*, w = -d. Orientation terms k_rot/2 tr(I - R_d^T R).
// The strategy and constants are the law's (dl_gains); p_G_home [m] is the load's home grasp.
#ifndef DUALARM_LYAPUNOV_H_
#define DUALARM_LYAPUNOV_H_

#include <mujoco/mujoco.h>

#include "law_core.h"
#include "law_path.h"

// Weights of the leader's / follower's kinetic energy in V: PF 1/(1+kf), kf the mean of the
// six wrench gains (LyapunovForm.kinetic_weights); PP 1.
void dl_kinetic_weights(mjtNum w[2], const dl_gains* g);

// The potential part of V [J] at state s for the (moved) setpoint sp (lyapunov.py potential).
mjtNum dl_potential(const dl_gains* g, const mjtNum p_G_home[3], const dl_state* s,
                    const dl_setpoint* sp);

// Sensor spring energy 1/2 ks |d|^2 + kr (1 - cos theta) [J] (lyapunov.py spring_energy).
mjtNum dl_spring_energy(const dl_gains* g, const dl_state* s);

// The paper's dV/dt [W]: PP (4.46) -xd1^T Kv xd1 - xd2^T Kv xd2; PF (4.59) -xd1^T Kv xd1.
mjtNum dl_predicted_dissipation(const dl_gains* g, const mjtNum xdot[2][6]);

// The moved setpoint's rates at t [s] (References.rates): targets' twists (2 x 6) [m/s,
// rad/s] pdot_id = v_L + w_L x (p_id - p_L), w_id = w_L, and dF_d/dt (6) = w_L x F_d per part.
void dl_reference_rates(mjtNum twists[2][6], mjtNum F_d_dot[6], const dl_path* path,
                        const dl_setpoint* moved, mjtNum t);

// P_ref = dV/dt at frozen state [W] (lyapunov.py reference_power, THEORY section 7).
mjtNum dl_reference_power(const dl_gains* g, const mjtNum p_G_home[3], const dl_state* s,
                          const dl_setpoint* sp, const mjtNum twists[2][6],
                          const mjtNum F_d_dot[6]);

#endif  // DUALARM_LYAPUNOV_H_
