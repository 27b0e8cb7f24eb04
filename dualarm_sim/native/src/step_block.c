// dualarm_step_block: the runner's step loop for a block of steps, in C.
//
// With the compiled backend the whole closed loop (the law plugin) and the monitor's
// per-step quantities (the monitor sensor plugin) are inside mj_step, so the only Python
// left per step was the loop itself: mj_step, the divergence test, and copying the monitor
// sensor's row (and, sampled, the held sample) out of the data. This does exactly that for
// up to n steps, with no Python (ctypes releases the GIL for the call, so the sinks' threads
// run meanwhile), and stops after the first step whose state has diverged, as
// runner.divergence judges it: a MuJoCo warning, a non-finite qvel or qpos, or a joint
// speed above qvel_runaway. runner.py's per-step loop is the reference (tests/test_block_step.py).

#include <math.h>
#include <string.h>

#include <mujoco/mujoco.h>

// Which test stopped the block (runner.divergence then words it).
enum { STEP_OK = 0, STEP_WARNING = 1, STEP_NONFINITE = 2, STEP_RUNAWAY = 3 };

static int diverged(const mjModel* m, const mjData* d, double qvel_runaway) {
  for (int i = 0; i < mjNWARNING; i++) {
    if (d->warning[i].number) return STEP_WARNING;
  }
  // runner.divergence: speed = max|qvel| (NaN if any is NaN), finite(speed) and finite(sum qpos)
  double speed = 0.0, qsum = 0.0;
  int nan = 0;
  for (int i = 0; i < m->nv; i++) {
    double v = fabs(d->qvel[i]);
    if (v != v) nan = 1;
    if (v > speed) speed = v;
  }
  for (int i = 0; i < m->nq; i++) qsum += d->qpos[i];
  if (nan || !isfinite(speed) || !isfinite(qsum)) return STEP_NONFINITE;
  if (speed > qvel_runaway) return STEP_RUNAWAY;
  return STEP_OK;
}

// Step (m, d) up to n times. After step i (0-based) it copies, when the buffer is not NULL:
//   rows[i*row_dim ..]   = sensordata[row_adr .. row_adr + row_dim)  (state k+i's monitor row)
//   held[i*held_dim ..]  = plugin_state[held_adr .. held_adr + held_dim)
//   qpos[i*nq ..]        = qpos (the state after the step)
// and stops after a step whose state diverged (*why = STEP_*). Returns the steps taken.
int dualarm_step_block(const mjModel* m, mjData* d, int n, double qvel_runaway,
                       double* rows, int row_adr, int row_dim,
                       double* held, int held_adr, int held_dim,
                       double* qpos, int* why) {
  *why = STEP_OK;
  for (int i = 0; i < n; i++) {
    mj_step(m, d);
    if (rows) memcpy(rows + (size_t)i * row_dim, d->sensordata + row_adr, sizeof(double) * row_dim);
    if (held) {
      memcpy(held + (size_t)i * held_dim, d->plugin_state + held_adr, sizeof(double) * held_dim);
    }
    if (qpos) memcpy(qpos + (size_t)i * m->nq, d->qpos, sizeof(double) * m->nq);
    int w = diverged(m, d, qvel_runaway);
    if (w != STEP_OK) {
      *why = w;
      return i + 1;
    }
  }
  return n;
}
