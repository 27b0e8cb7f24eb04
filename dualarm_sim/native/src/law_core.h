// The cooperative control laws of THEORY section 3 as plain C on one measured state.
//
// Exactly the equations of dualarm_sim/controllers/laws.py, position_position.py,
// position_force.py and base.py (the Python reference): world-frame vectors, a wrench or
// twist is force [N] / linear velocity [m/s] first, then torque [N m] / angular velocity
// [rad/s]; rotations are row-major 3x3. Index 0 = leader, 1 = follower. Independent of the
// plugin mechanism, so a second plugin (e.g. a sensor plugin computing V's parts) can share it.
#ifndef DUALARM_LAW_CORE_H_
#define DUALARM_LAW_CORE_H_

#include <mujoco/mujoco.h>

#define DL_SETPOINT_SIZE 30  // p_1d (3), R_1d (9), p_2d (3), R_2d (9), F_d (6)

typedef enum { DL_PP = 0, DL_PF = 1 } dl_strategy;

// Gains and sensor constants (controllers/base.py Gains; scene.py ks, kr).
typedef struct {
  dl_strategy strategy;
  mjtNum kp[3], kv[3];             // [N/m], [N s/m] per world axis
  mjtNum kp_rot, kv_rot;           // [N m/rad], [N m s/rad]
  mjtNum kf[6];                    // [-] follower force gain (PF)
  mjtNum follower_kv, follower_kv_rot;  // optional follower damping (PF)
  mjtNum joint_power_injection;    // [N m s/rad] testing only: + c qd on every joint
  mjtNum ks, kr;                   // sensor stiffness [N/m], [N m/rad]
} dl_gains;

// A measured state (controllers/base.py ArmsState) for one evaluation.
typedef struct {
  mjtNum p[2][3], R[2][9], xdot[2][6];
  mjtNum p_G[3], R_G[9];
  mjtNum F_s[6];                   // sensed wrench, load on follower
} dl_state;

// Setpoint (controllers/references.py Setpoint), flattened as DL_SETPOINT_SIZE numbers.
typedef struct {
  mjtNum p_d[2][3], R_d[2][9], F_d[6];
} dl_setpoint;

void dl_setpoint_unpack(dl_setpoint* sp, const mjtNum* flat);

// Sensor model, laws.py spring_wrench: F_s = [ks (p_G - p_2), kr vee(R_G R_2^T)].
void dl_spring_wrench(mjtNum F_s[6], const mjtNum p_G[3], const mjtNum R_G[9],
                      const mjtNum p_2[3], const mjtNum R_2[9], mjtNum ks, mjtNum kr);

// Commanded tool wrenches W (2 x 6): PP (4.12)/(4.13) or PF (4.12)/(4.47), no gravity term.
void dl_law(mjtNum W[2][6], const dl_state* s, const dl_setpoint* sp, const dl_gains* g);

// Measure both arms' tool frames, twists and Jacobians (J: 2 x 6 x nv, row-major) from d
// (needs position kinematics), as controllers/base.py measure does.
void dl_measure(dl_state* s, mjtNum* J, const mjModel* m, const mjData* d,
                const int tool_site[2], int grasp_site, const dl_gains* g);

// Joint torques tau (nv) = sum_a J_a^T W_a + c qd (base.py Controller.evaluate).
void dl_joint_torque(mjtNum* tau, const mjtNum* J, const mjtNum W[2][6], const mjtNum* qvel,
                     int nv, mjtNum injection);

#endif  // DUALARM_LAW_CORE_H_
