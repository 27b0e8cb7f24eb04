// Counter-based Gaussian noise for the sensor chain: sample n of a run with seed s gives the
// same six numbers in C and in Python (dualarm_sim/controllers/noise.py), with no generator
// state beyond the sample counter n (which lives in mjData's plugin state).
//
//   base   = splitmix64(splitmix64(seed) ^ stream)
//   u(n,j) = ((splitmix64(base + 6 n + j) >> 11) + 0.5) 2^-53        in (0, 1), j = 0..5
//   z[2i], z[2i+1] = sqrt(-2 ln u(n,2i)) (cos, sin)(2 pi u(n,2i+1))  (Box-Muller), i = 0..2
//
// Integer arithmetic is modulo 2^64; the uniforms are exact, the Gaussians agree to the last
// bits of libm's log/sin/cos.
#ifndef DUALARM_NOISE_H_
#define DUALARM_NOISE_H_

#include <math.h>
#include <stdint.h>

static inline uint64_t dl_splitmix64(uint64_t x) {
  uint64_t z = x + 0x9E3779B97F4A7C15ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

// Six standard normal numbers of sample n.
static inline void dl_gaussian6(double z[6], uint64_t seed, uint64_t stream, uint64_t n) {
  const double two_pi = 6.283185307179586;
  uint64_t base = dl_splitmix64(dl_splitmix64(seed) ^ stream);
  for (int i = 0; i < 3; i++) {
    double u1 = ((double)(dl_splitmix64(base + 6*n + 2*i) >> 11) + 0.5) * 0x1.0p-53;
    double u2 = ((double)(dl_splitmix64(base + 6*n + 2*i + 1) >> 11) + 0.5) * 0x1.0p-53;
    double r = sqrt(-2.0 * log(u1));
    z[2*i] = r * cos(two_pi * u2);
    z[2*i+1] = r * sin(two_pi * u2);
  }
}

#endif  // DUALARM_NOISE_H_
