/* XLA:CPU FFI kernels for the SS-PER replay step (sspdqn_jax/replay_kernel.py builds and registers them).
 *
 * The same arithmetic as replay.py's XLA path (tier ratios, quotas, the four-level inverse-CDF descent over
 * exact block sums, eq. (5) / global importance weights, the priority update with re-tiering and exact
 * block refresh), written as plain loops: on XLA:CPU the XLA path costs one runtime thunk per small op,
 * ~40 thunks a step, while these are two calls. Written against the plain C API of XLA FFI (c_api.h) so
 * it compiles in a fraction of a second with any C compiler, no C++ templates.
 *
 * Every buffer may carry leading batch dimensions (jax.ffi vmap_method="broadcast_all"); the kernels loop
 * over the instances. Floating point: sums are sequential left-to-right chains; compile without fast-math
 * or FP contraction so results do not depend on the machine.
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "xla/ffi/api/c_api.h"

enum { FLAT = 0, FIXED = 1, DYNAMIC = 2 };
enum { IS_OFF = 0, IS_TIER = 1, IS_GLOBAL = 2 };
#define NT 3

static XLA_FFI_Buffer *arg(XLA_FFI_CallFrame *f, int i) { return (XLA_FFI_Buffer *)f->args.args[i]; }
static XLA_FFI_Buffer *ret(XLA_FFI_CallFrame *f, int i) { return (XLA_FFI_Buffer *)f->rets.rets[i]; }
static int64_t numel(const XLA_FFI_Buffer *b) {
  int64_t n = 1;
  for (int64_t i = 0; i < b->rank; i++) n *= b->dims[i];
  return n;
}
static int64_t dim(const XLA_FFI_Buffer *b, int from_end) { return b->dims[b->rank - from_end]; }

/* Answers XLA's metadata query (API version of these headers); 1 when the call was such a query. */
static int metadata(XLA_FFI_CallFrame *f) {
  if (f->extension_start == NULL || f->extension_start->type != XLA_FFI_Extension_Metadata) return 0;
  XLA_FFI_Metadata *m = ((XLA_FFI_Metadata_Extension *)f->extension_start)->metadata;
  m->api_version.struct_size = XLA_FFI_Api_Version_STRUCT_SIZE;
  m->api_version.extension_start = NULL;
  m->api_version.major_version = XLA_FFI_API_MAJOR;
  m->api_version.minor_version = XLA_FFI_API_MINOR;
  m->traits = 0;
  m->state_type_id.type_id = 0; /* XLA_FFI_UNKNOWN_TYPE_ID */
  return 1;
}

#define ROTL(x, r) (((x) << (r)) | ((x) >> (32 - (r))))
#define MIX(r) (x1 += x2, x2 = ROTL(x2, r) ^ x1)

/* u[i] = jax.random.uniform(key, (n,))[i]: threefry-2x32 (20 rounds, jax's default hash) of the
 * partitionable counter (hi, lo) = (0, i), bits = x1 ^ x2 (bit for bit, tested). Straight-line rounds on
 * independent counters, so the compiler vectorises the loop. */
__attribute__((target_clones("avx2", "default"))) /* integer only: the same bits either way */
static void uniforms(uint32_t k1, uint32_t k2, int64_t n, float *u) {
  const uint32_t k3 = k1 ^ k2 ^ 0x1BD11BDAu;
  for (int64_t i = 0; i < n; i++) {
    uint32_t x1 = k1, x2 = (uint32_t)i + k2;
    MIX(13), MIX(15), MIX(26), MIX(6), x1 += k2, x2 += k3 + 1u;
    MIX(17), MIX(29), MIX(16), MIX(24), x1 += k3, x2 += k1 + 2u;
    MIX(13), MIX(15), MIX(26), MIX(6), x1 += k1, x2 += k2 + 3u;
    MIX(17), MIX(29), MIX(16), MIX(24), x1 += k2, x2 += k3 + 4u;
    MIX(13), MIX(15), MIX(26), MIX(6), x1 += k3, x2 += k1 + 5u;
    union { uint32_t i; float f; } one = {((x1 ^ x2) >> 9) | 0x3F800000u};
    u[i] = one.f - 1.0f;
  }
}

/* Sum of n floats in a fixed order: eight interleaved partial sums (vectorisable, no long dependency
 * chain), combined pairwise. The order is part of the kernel's definition (no -ffast-math reassociation). */
static inline float sum_row(const float *x, int64_t n) {
  if (n < 16) { /* short rows (fan-out k at 10k slots): a plain left-to-right chain */
    float s = x[0];
    for (int64_t i = 1; i < n; i++) s += x[i];
    return s;
  }
  float a[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + 8 <= n; i += 8)
    for (int j = 0; j < 8; j++) a[j] += x[i + j];
  for (int j = 0; i < n; i++, j++) a[j] += x[i];
  return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
}

/* Inclusive prefix chain c_j = c_{j-1} + x_j (as replay._prefix): monotone under rounding, and flat exactly
 * over zero masses. */
static inline void prefix(const float *x, int n, float *c) {
  float acc = x[0];
  c[0] = acc;
  for (int j = 1; j < n; j++) c[j] = acc = acc + x[j];
}

/* replay._choose on a prefix chain c of n >= 1 masses: i = #{j : c_j <= u c_last}, clamped to the first j
 * with c_j == c_last, so a zero-mass child is never chosen when any child has mass. */
static inline int choose_in(const float *c, int n, float u) {
  const float total = c[n - 1], target = u * total;
  int i = 0, last = 0;
  for (int j = 0; j < n; j++) {
    i += c[j] <= target;
    last += c[j] < total;
  }
  return i < last ? i : last;
}

static inline int choose(const float *x, int n, float u) {
  float c[4096];
  prefix(x, n, c);
  return choose_in(c, n, u);
}

/* replay.tier_ratios and replay.tier_quotas. */
static void ratios_and_quotas(const float *mass, const int32_t *sizes, const float *mean_td, const float *prm,
                              int batch, float *rho, int32_t *q) {
  const int mode = (int)prm[0];
  const float *fixed = prm + 1, rho_min = prm[4];
  const float total = (mass[0] + mass[1]) + mass[2];
  const float sm = (mean_td[0] + mean_td[1]) + mean_td[2];
  float strat[NT];
  int n_ne = 0;
  for (int t = 0; t < NT; t++) {
    float e = sm > 0 ? mean_td[t] / sm : (float)(1.0 / NT);
    e = e > rho_min ? e : rho_min;
    strat[t] = sizes[t] > 0 ? (mode == FIXED ? fixed[t] : e) : 0.0f;
    n_ne += sizes[t] > 0;
  }
  const float s = (strat[0] + strat[1]) + strat[2];
  for (int t = 0; t < NT; t++) {
    float st = s > 0 ? strat[t] / s : (float)(sizes[t] > 0) / (float)(n_ne > 1 ? n_ne : 1);
    float fl = total > 0 ? mass[t] / total : 0.0f;
    rho[t] = mode == FLAT ? fl : st;
  }
  int32_t base[NT], sum_base = 0;
  float frac[NT];
  for (int t = 0; t < NT; t++) {
    const float x = rho[t] * (float)batch;
    base[t] = (int32_t)floorf(x);
    frac[t] = rho[t] > 0 ? x - (float)base[t] : -1.0f;
    sum_base += base[t];
  }
  const int32_t left = batch - sum_base;
  int32_t sum_q = 0;
  int amax = 0;
  for (int j = 0; j < NT; j++) {
    int rank = 0;
    for (int i = 0; i < NT; i++) rank += (frac[i] > frac[j]) || (frac[i] == frac[j] && i < j);
    q[j] = base[j] + (rank < left && rho[j] > 0);
    sum_q += q[j];
    if (rho[j] > rho[amax]) amax = j;
  }
  if (rho[amax] > 0) q[amax] += batch - sum_q;
}

/* sample: args key u32[.., 2], pa f32[.., 3, nb, bs], block_mass f32[.., 3, nb], tier_count i32[.., 3],
 * count i32[..], tier_mean_td f32[.., 3], params f32[.., 7] (ratio_mode, fixed_ratios[3], rho_min, is_mode,
 * beta); rets indices i32[.., B], weights f32[.., B], tiers i32[.., B]. */
XLA_FFI_Error *sspdqn_replay_sample(XLA_FFI_CallFrame *f) {
  if (metadata(f) || f->stage != XLA_FFI_ExecutionStage_EXECUTE) return NULL;
  const XLA_FFI_Buffer *pa_b = arg(f, 1), *bm_b = arg(f, 2);
  const int64_t n_inst = numel(arg(f, 4)), nb = dim(pa_b, 2), bs = dim(pa_b, 1);
  const int batch = (int)dim(ret(f, 0), 1);
  int k = (int)floor(sqrt((double)bs));
  while ((int64_t)(k + 1) * (k + 1) <= bs) k++;
  while ((int64_t)k * k > bs) k--;
  const int64_t groups = nb / k;
  /* Scratch: uniforms, group chains, block chains. */
  float *u = malloc(sizeof(float) * (size_t)(5 * batch + NT * groups + NT * nb));
  if (u == NULL) return NULL; /* out of memory: outputs left as they are (never at mini-batch sizes) */
  float *gcs = u + 5 * batch, *bcs = gcs + NT * groups;
  for (int64_t n = 0; n < n_inst; n++) {
    const uint32_t *key = (const uint32_t *)arg(f, 0)->data + 2 * n;
    const float *pa = (const float *)pa_b->data + n * NT * nb * bs;
    const float *bm = (const float *)bm_b->data + n * NT * nb;
    const int32_t *sizes = (const int32_t *)arg(f, 3)->data + NT * n;
    const int32_t count = ((const int32_t *)arg(f, 4)->data)[n];
    const float *mean_td = (const float *)arg(f, 5)->data + NT * n;
    const float *prm = (const float *)arg(f, 6)->data + 7 * n;
    int32_t *out_idx = (int32_t *)ret(f, 0)->data + batch * n;
    float *out_w = (float *)ret(f, 1)->data + batch * n;
    int32_t *out_tier = (int32_t *)ret(f, 2)->data + batch * n;
    const int mode = (int)prm[0], is_mode = (int)prm[5];
    const float beta = prm[6];

    float mass[NT], rho[NT];
    int32_t q[NT];
    for (int t = 0; t < NT; t++) mass[t] = sum_row(bm + t * nb, nb);
    ratios_and_quotas(mass, sizes, mean_td, prm, batch, rho, q);
    const float total = (mass[0] + mass[1]) + mass[2];
    /* The group and block levels search the same chains for every draw: build them once. */
    float gsum[4096];
    for (int t = 0; t < NT; t++) {
      for (int64_t g = 0; g < groups; g++) gsum[g] = sum_row(bm + t * nb + g * k, k);
      prefix(gsum, (int)groups, gcs + t * groups);
      for (int64_t g = 0; g < groups; g++) prefix(bm + t * nb + g * k, k, bcs + t * nb + g * k);
    }
    /* u rows: tier (flat mode), group, block, sub-block, slot, as replay._draw_tree. Each level below is
     * a loop over independent draws, so the CPU overlaps their short dependency chains. */
    uniforms(key[0], key[1], 5 * (int64_t)batch, u);
    const float *u_tier = u, *u_group = u + batch, *u_block = u + 2 * batch, *u_sub = u + 3 * batch;
    const float *u_pos = u + 4 * batch;
    for (int d = 0; d < batch; d++)
      out_tier[d] = mode == FLAT ? choose(mass, NT, u_tier[d]) : (d >= q[0]) + (d >= q[0] + q[1]);
    for (int d = 0; d < batch; d++) {
      const int t = out_tier[d];
      const int group = choose_in(gcs + t * groups, (int)groups, u_group[d]);
      out_idx[d] = group * k + choose_in(bcs + t * nb + group * k, k, u_block[d]); /* block, for now */
    }
    for (int d = 0; d < batch; d++) {
      const int64_t block = out_idx[d];
      const float *row = pa + (out_tier[d] * nb + block) * bs;
      float ssum[4096];
      for (int i = 0; i < k; i++) ssum[i] = sum_row(row + i * k, k);
      const int sub = choose(ssum, k, u_sub[d]);
      const int pos = choose(row + sub * k, k, u_pos[d]);
      out_idx[d] = (int32_t)(block * bs + sub * k + pos);
      out_w[d] = row[sub * k + pos]; /* pa_i, for now */
    }
    /* replay._is_weights: eq. (5) (N = group size, P within the group) or the global marginal. */
    float w_max = 0.0f;
    for (int d = 0; d < batch; d++) {
      const int t = out_tier[d];
      const float pa_i = out_w[d], m_t = mass[t];
      const float n_group = mode == FLAT ? (float)count : (float)sizes[t];
      const float m_group = mode == FLAT ? total : m_t;
      const float p_local = pa_i / (m_group > 0 ? m_group : 1.0f);
      const float share = mode == FLAT ? p_local : (float)q[t] / (float)batch * pa_i / (m_t > 0 ? m_t : 1.0f);
      const float prob = is_mode == IS_GLOBAL ? share : p_local;
      const float n_ref = is_mode == IS_GLOBAL ? (float)count : n_group;
      const float w = pa_i <= 0 ? 0.0f : (is_mode == IS_OFF ? 1.0f : powf(n_ref * prob, -beta));
      out_w[d] = w;
      if (w > w_max) w_max = w;
    }
    const float denom = is_mode == IS_OFF ? 1.0f : (w_max > FLT_MIN ? w_max : FLT_MIN);
    for (int d = 0; d < batch; d++) out_w[d] /= denom;
  }
  free(u);
  return NULL;
}

static int tier_of(float d, float tau_h, float tau_l) { return d >= tau_h ? 0 : (d >= tau_l ? 1 : 2); }

/* update_priorities for n <= 1024 draws: args priority f32[.., nb, bs], pa f32[.., 3, nb, bs], block_mass
 * f32[.., 3, nb], tier_count i32[.., 3], max_priority f32[..], tier_mean_td f32[.., 3], indices i32[.., n],
 * td f32[.., n], tiers i32[.., n] (-1: the slot's current tier), params f32[.., 5] (alpha, epsilon, tau_h,
 * tau_l, retier); rets: the first six, updated (aliased to the arguments by the caller). */
XLA_FFI_Error *sspdqn_replay_update(XLA_FFI_CallFrame *f) {
  if (metadata(f) || f->stage != XLA_FFI_ExecutionStage_EXECUTE) return NULL;
  for (int i = 0; i < 6; i++) /* only if XLA did not alias them */
    if (ret(f, i)->data != arg(f, i)->data) memcpy(ret(f, i)->data, arg(f, i)->data, numel(arg(f, i)) * 4);
  const XLA_FFI_Buffer *pa_b = arg(f, 1);
  const int64_t n_inst = numel(arg(f, 4)), nb = dim(pa_b, 2), bs = dim(pa_b, 1);
  const int n = (int)dim(arg(f, 6), 1);
  int cur[1024], old[1024], valid[1024], writes[1024];
  for (int64_t in = 0; in < n_inst; in++) {
    float *prio = (float *)ret(f, 0)->data + in * nb * bs;
    float *pa = (float *)ret(f, 1)->data + in * NT * nb * bs;
    float *bm = (float *)ret(f, 2)->data + in * NT * nb;
    int32_t *tcount = (int32_t *)ret(f, 3)->data + NT * in;
    float *max_p = (float *)ret(f, 4)->data + in;
    float *mean_td = (float *)ret(f, 5)->data + NT * in;
    const int32_t *idx = (const int32_t *)arg(f, 6)->data + n * in;
    const float *td = (const float *)arg(f, 7)->data + n * in;
    const int32_t *tiers = (const int32_t *)arg(f, 8)->data + n * in;
    const float *prm = (const float *)arg(f, 9)->data + 5 * in;
    const float alpha = prm[0], eps = prm[1], tau_h = prm[2], tau_l = prm[3];
    const int retier = prm[4] > 0.5f;
    /* All reads before any write, as in the XLA path (gather, then scatter). */
    int n_t[NT] = {0, 0, 0};
    float sum_t[NT] = {0.0f, 0.0f, 0.0f};
    for (int j = 0; j < n; j++) {
      const int64_t slot = idx[j];
      cur[j] = 0;
      valid[j] = 0;
      for (int t = NT - 1; t >= 0; t--)
        if (pa[t * nb * bs + slot] > 0) cur[j] = t, valid[j] = 1;
      old[j] = tiers[j] < 0 ? cur[j] : tiers[j];
      if (valid[j] && old[j] >= 0 && old[j] < NT) n_t[old[j]]++, sum_t[old[j]] += fabsf(td[j]);
    }
    for (int t = 0; t < NT; t++)
      if (n_t[t] > 0) mean_td[t] = sum_t[t] / (float)n_t[t];
    float new_max = *max_p;
    for (int j = 0; j < n; j++) {
      int last = 1;
      for (int l = j + 1; l < n && last; l++) last = idx[l] != idx[j];
      writes[j] = valid[j] && last;
      if (!writes[j]) continue;
      const int64_t slot = idx[j];
      const float d = fabsf(td[j]), p = d + eps;
      float pw = powf(p, alpha);
      pw = pw > FLT_MIN ? pw : FLT_MIN;
      const int nt = retier ? tier_of(d, tau_h, tau_l) : cur[j];
      prio[slot] = p;
      for (int t = 0; t < NT; t++) pa[t * nb * bs + slot] = t == nt ? pw : 0.0f;
      tcount[nt]++;
      tcount[cur[j]]--;
      if (p > new_max) new_max = p;
      old[j] = nt; /* reuse: the new tier, for the refresh below */
    }
    *max_p = new_max;
    for (int j = 0; j < n; j++) {
      if (!writes[j]) continue;
      const int64_t b = idx[j] / bs;
      const int rows[2] = {cur[j], old[j]};
      for (int r = 0; r < 2; r++) bm[rows[r] * nb + b] = sum_row(pa + (rows[r] * nb + b) * bs, bs);
    }
  }
  return NULL;
}
