/* Stage "collide": wind particles against voxel particles (paper eqs. 5-6, docs/method.md).
 *
 * Each wind has a collision space (eq. 6) cut into cubic cells of edge >= the largest sum of
 * radii, so every hit lies in the 3x3x3 cells around a voxel particle. Every step: live wind
 * particles inside their wind's space are counted per cell (integer atomics), the counts are
 * scanned into cell starts (two passes of serial blocks: deterministic), the particles'
 * positions and velocities are copied into the cells (so that the gather reads each run of cells
 * as one stream instead of chasing a slot index into the wind arrays), and each voxel particle
 * gathers
 *     F_big = sum over hits p of c w_p (v_p - v_vp)   (= sum of dv_p / dt, dv_p = c w_p dt (v_p - v_vp))
 * with w_p = 1 (paper) or, improved, (g_p |v_p| / 6.5)^2 (m/s: the default wind's mean birth speed,
 * clsway.stages.wind.DRAG_REFERENCE_SPEED; g_p the particle's gust factor): the wind particles of
 * a faster wind stand further apart (a frame's births spread over a longer stretch of path), so
 * with w_p = 1 a faster wind would hit no harder; with it, the push grows as the square of the
 * wind's speed, as drag does. A gust is a particle's push, not its speed: the gusts' pattern is
 * carried down the path at the wind's own speed (Taylor's frozen turbulence), as fronts.
 * Wind particles outside every space are never binned; voxel particles outside test nothing.
 * The order of particles within a cell depends on the atomics, so the gather sums fixed-point
 * integers (steps of 1/FORCE_QUANTUM m/s^2): the sum, and so the run, is the same whatever that
 * order. After the scan every cell notes whether its 3x3x3 neighbourhood holds a wind particle
 * (cell_near), so that a voxel particle with none around it (most of a forest: 76% of the paper
 * trees' particles near a wind road) tests nothing after one load.
 *
 * Buffers (N wind slots, W winds (paths), C cells over all winds, Sb scan blocks, P voxel
 * particles, B lattice blocks, T trees):
 *   wind_path         (N,)    int32    wind of each slot
 *   space_lo          (W,3)   float32  collision space corner (m)
 *   space_inv_edge    (W,)    float32  1 / cell edge (1/m)
 *   space_dims        (W,3)   int32    cells along x, y, z (cells)
 *   space_cell_start  (W+1,)  int32    first cell of each wind's space
 *   path_radius       (W,)    float32  wind particle radius (m)
 *   path_coupling     (W,)    float32  c (1/s)
 *   path_drag         (W,)    float32  a hit's weight is (g_p |v_p|)^2 x this (s^2/m^2; 0: weight 1, the paper's)
 *   wind_gust         (N,)    float32  gust factor g_p of each slot
 *   wind_birth        (N,)    int32    birth step (steps), -1 when dead
 *   wind_pos          (N,3)   float32  positions (m)
 *   wind_vel          (N,3)   float32  velocities (m/s)
 *   wind_cell         (N,)    int32    out of count: cell of each slot, -1 if not binned
 *   cell_count        (C,)    int32    count: in/out (+1 per particle); scatter: in/out (back to 0)
 *   scan_block_sum    (Sb,)   int32    particles in each scan block of scan_block_size cells
 *   cell_start        (C+1,)  int32    first entry of each cell; [C] = entries in all
 *   cell_wind         (N,8)   float32  binned wind particles grouped by cell (m, m/s): position, 0,
 *                                      velocity, weight (32 bytes: one aligned half cache line)
 *   cell_near         (C,)    uint8    out of near: 1 where the 3x3x3 cells around a cell (in its space) hold a wind particle
 *   tree_particle_start (T+1,) int32   first voxel particle of each tree
 *   lattice_block_tree (B,)   int32    tree of each lattice block (LATTICE_LANES consecutive particles)
 *   tree_lattice_block_start (T+1,) int32 first lattice block of each tree
 *   tree_particle_radius (T,) float32  a voxel particle's wind-hit radius (m): half the full-resolution voxel
 *                                      edge, at every level of detail (the cells are sized for it)
 *   particle_pos      (P,3)   float32  voxel particle positions (m)
 *   particle_vel      (P,3)   float32  voxel particle velocities (m/s)
 *   particle_force_big (P,3)  float32  out: F_big per unit mass (m/s^2)
 *   particle_force_norm (P,)  float32  out of force_norm, once a frame: |F_big| (m/s^2)
 *   tree_push         (T,)    int32    in/out (zeroed before the gather): each tree's sum of |F_big| over its particles,
 *                                      in steps of 1 / TREE_PUSH_QUANTUM m/s^2 (m/s^2 / TREE_PUSH_QUANTUM; rounded per TREE_PUSH_LANES
 *                                      particles of a block, by integer atomics: the same whatever the order)
 * Scalars: cell_total (C), scan_block_size, path_count (W), lattice_blocks (B: the gather's work-items).
 */
#include "common.h"

inline int cell_index(int3 c, int w, __global const int *space_dims, __global const int *space_cell_start)
{
    const int3 n = load3_int(w, space_dims);
    return space_cell_start[w] + (c.z * n.y + c.y) * n.x + c.x;
}

/* Cell (x, y, z) of point p in wind w's space; 0 when outside it. */
inline int cell_of(float3 p, int w, __global const float *space_lo, __global const float *space_inv_edge,
                   __global const int *space_dims, int3 *cell)
{
    const float3 u = (p - load3(w, space_lo)) * space_inv_edge[w];
    const int3 c = convert_int3_sat_rtn(u);
    const int3 n = load3_int(w, space_dims);
    *cell = c;
    return u.x >= 0.0f && u.y >= 0.0f && u.z >= 0.0f && c.x < n.x && c.y < n.y && c.z < n.z;
}

__kernel void collide_count(const int count,
                            __global const int *wind_path,
                            __global const float *space_lo,
                            __global const float *space_inv_edge,
                            __global const int *space_dims,
                            __global const int *space_cell_start,
                            __global const int *wind_birth,
                            __global const float *wind_pos,
                            __global int *wind_cell,
                            __global int *cell_count)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int w = wind_path[i];
    int3 c;
    if (wind_birth[i] < 0 || !cell_of(load3(i, wind_pos), w, space_lo, space_inv_edge, space_dims, &c)) {
        wind_cell[i] = -1;
        return;
    }
    const int cell = cell_index(c, w, space_dims, space_cell_start);
    wind_cell[i] = cell;
    atomic_inc(&cell_count[cell]);
}

/* count = blocks; each work-item sums block_size cells. */
__kernel void collide_scan_blocks(const int count,
                                  const int cell_total,
                                  const int scan_block_size,
                                  __global const int *cell_count,
                                  __global int *scan_block_sum)
{
    const int b = get_global_id(0);
    if (b >= count) return;
    const int end = min(cell_total, (b + 1) * scan_block_size);
    int sum = 0;
    for (int c = b * scan_block_size; c < end; ++c) sum += cell_count[c];
    scan_block_sum[b] = sum;
}

/* count = blocks; each work-item adds up the blocks before its own, then writes its cells' starts. */
__kernel void collide_scan_cells(const int count,
                                 const int cell_total,
                                 const int scan_block_size,
                                 __global const int *cell_count,
                                 __global const int *scan_block_sum,
                                 __global int *cell_start)
{
    const int b = get_global_id(0);
    if (b >= count) return;
    int run = 0;
    for (int k = 0; k < b; ++k) run += scan_block_sum[k];
    const int end = min(cell_total, (b + 1) * scan_block_size);
    for (int c = b * scan_block_size; c < end; ++c) {
        cell_start[c] = run;
        run += cell_count[c];
    }
    if (b == count - 1) cell_start[cell_total] = run;
}

__kernel void collide_scatter(const int count,
                              __global const int *wind_path,
                              __global const float *path_drag,
                              __global const float *wind_gust,
                              __global const int *wind_cell,
                              __global const int *cell_start,
                              __global const float *wind_pos,
                              __global const float *wind_vel,
                              __global int *cell_count,
                              __global float *cell_wind)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int cell = wind_cell[i];
    if (cell < 0) return;
    const int e = cell_start[cell] + atomic_dec(&cell_count[cell]) - 1;
    const float3 u = load3(i, wind_vel);
    const float drag = path_drag[wind_path[i]];
    const float g = wind_gust[i];
    const float weight = drag > 0.0f ? ((u.x * u.x + u.y * u.y) + u.z * u.z) * (g * g) * drag : 1.0f;
    store4((float4)(load3(i, wind_pos), 0.0f), 2 * (size_t)e, cell_wind);
    store4((float4)(u, weight), 2 * (size_t)e + 1, cell_wind);
}

/* count = cells; one work-item per row of cells along x (cell_rows of them over all winds' spaces):
 * whether each cell's 3x3x3 neighbourhood (clipped to its space) holds a wind particle, after the
 * scan. The 9 rows around are summed per x, then a window of 3 along x: no division per cell. */
__kernel void collide_near(const int count,
                           const int cell_rows,
                           const int path_count,
                           __global const int *space_dims,
                           __global const int *space_cell_start,
                           __global const int *cell_start,
                           __global uchar *cell_near)
{
    int r = get_global_id(0);
    if (r >= cell_rows) return;
    int w = 0;
    int3 n = load3_int(0, space_dims);
    while (w + 1 < path_count && r >= n.y * n.z) {
        r -= n.y * n.z;
        n = load3_int(++w, space_dims);
    }
    const int y = r % n.y, z = r / n.y;
    const int base = space_cell_start[w];
    int rows[9], k = 0;
    for (int zz = max(z - 1, 0); zz <= min(z + 1, n.z - 1); ++zz)
        for (int yy = max(y - 1, 0); yy <= min(y + 1, n.y - 1); ++yy)
            rows[k++] = base + (zz * n.y + yy) * n.x;
    const int row = base + (z * n.y + y) * n.x;
    int around = 0;  /* most rows of a forest's space have no wind particle in the 9 rows around */
    for (int j = 0; j < k; ++j) around += cell_start[rows[j] + n.x] - cell_start[rows[j]];
    if (around == 0) {
        for (int x = 0; x < n.x; ++x) cell_near[row + x] = 0;
        return;
    }
    int before = 0;  /* the 9 rows' entries at x - 1 */
    int here = 0;
    for (int j = 0; j < k; ++j) here += cell_start[rows[j] + 1] - cell_start[rows[j]];
    for (int x = 0; x < n.x; ++x) {
        int after = 0;
        if (x + 1 < n.x)
            for (int j = 0; j < k; ++j) after += cell_start[rows[j] + x + 2] - cell_start[rows[j] + x + 1];
        cell_near[row + x] = before + here + after > 0;
        before = here;
        here = after;
    }
}

/* A block's lanes (floatL: LATTICE_LANES of them, a float where it is 1: on a GPU a work-item is
 * a particle) are tested together against each wind particle. */
#define LANE_BITS (((intL)(1)) << LANE_INDEX)
#define lane_quantize(x) convert_longL_rte((x) * FORCE_QUANTUM)
#define lane_hits_only(q, hit) ((convert_longL(hit) != 0) ? (q) : (longL)(0))

/* The hits of the binned wind particles in cells lo..hi (inclusive) of wind w's space on the lanes
 * in `lanes` (bit e: particle e, at x, y, z lane e, velocity vx, vy, vz lane e), added to fx, fy,
 * fz in fixed point. Each candidate is tested against all the lanes at once, and its dv is
 * quantized on all of them and kept where it hits: a hit's test and its dv are the very
 * operations the one-particle sum would do, and fixed point makes the order of the sum free. */
inline void gather_box(const int3 lo, const int3 hi, const int lanes, const int w, const floatL x,
                       const floatL y, const floatL z, const floatL vx, const floatL vy,
                       const floatL vz, const float reach2, const float coupling,
                       __global const int *space_dims, __global const int *space_cell_start,
                       __global const int *cell_start, __global const float *cell_wind, longL *fx,
                       longL *fy, longL *fz)
{
    const intL wanted = ((intL)(lanes) & LANE_BITS) != 0;
    /* the cells of one row along x are consecutive, and so are their entries: one run a row */
    for (int cz = lo.z; cz <= hi.z; ++cz)
        for (int cy = lo.y; cy <= hi.y; ++cy) {
            const int row = cell_index((int3)(0, cy, cz), w, space_dims, space_cell_start);
            const int end = cell_start[row + hi.x + 1];
            for (int e = cell_start[row + lo.x]; e < end; ++e) {
                const float4 p = load4(2 * (size_t)e, cell_wind);
                const floatL rx = p.x - x, ry = p.y - y, rz = p.z - z;
                const intL hit = (rx * rx + ry * ry + rz * rz < reach2) & wanted & LANE_BITS;
                const int mask = any_laneL(hit);
                if (mask == 0) continue;
                const float4 u = load4(2 * (size_t)e + 1, cell_wind);
                const float push = coupling * u.w;
                *fx += lane_hits_only(lane_quantize(push * (u.x - vx)), hit);
                *fy += lane_hits_only(lane_quantize(push * (u.y - vy)), hit);
                *fz += lane_hits_only(lane_quantize(push * (u.z - vz)), hit);
            }
        }
}

/* One work-item per lattice block (LATTICE_LANES consecutive particles of one tree, as the
 * lattice steps them): the block's particles that lie in a cell with wind around are tested
 * together against the wind particles of the cells around all of them (their 3x3x3 cells' union:
 * a block along a column of the lattice spans 2 or 3 cells, so about 45 cells instead of 8 x 27),
 * or, where the union is larger than the particles' own neighbourhoods together (a block that
 * wraps to another column), each against its own 3x3x3 cells. Either way a particle meets every
 * wind particle of its own 3x3x3 cells (every hit lies there: cells are at least a reach wide),
 * and its sum is the same to the bit. */
__kernel void collide_gather(const int count,
                             const int lattice_blocks,
                             const int path_count,
                             __global const float *space_lo,
                             __global const float *space_inv_edge,
                             __global const int *space_dims,
                             __global const int *space_cell_start,
                             __global const float *path_radius,
                             __global const float *path_coupling,
                             __global const int *cell_start,
                             __global const uchar *cell_near,
                             __global const float *cell_wind,
                             __global const int *tree_particle_start,
                             __global const int *lattice_block_tree,
                             __global const int *tree_lattice_block_start,
                             __global const float *tree_particle_radius,
                             __global const float *particle_pos,
                             __global const float *particle_vel,
                             __global float *particle_force_big,
                             __global int *tree_push)
{
    const int b = get_global_id(0);
    if (b >= lattice_blocks) return;
    const int tree = lattice_block_tree[b];
    const int i0 = tree_particle_start[tree] + (b - tree_lattice_block_start[tree]) * LATTICE_LANES;
    const int lanes = least(LATTICE_LANES, tree_particle_start[tree + 1] - i0);
    const float r_particle = tree_particle_radius[tree];
    float px[LATTICE_LANES], py[LATTICE_LANES], pz[LATTICE_LANES];
    for (int k = 0; k < LATTICE_LANES; ++k) {
        const float3 q = k < lanes ? load3(i0 + k, particle_pos) : (float3)(0.0f);
        px[k] = q.x; py[k] = q.y; pz[k] = q.z;
    }
    /* Most of a forest's blocks have no wind around any of their particles (41 of the paper
     * forest's 200 trees are hit in a step): their velocities are never read, and they leave
     * with F_big 0 before the sums (the gather took 225 ms a step at 200 trees with every block
     * loading them; the result is the same). */
    int windy = 0;
    floatL vx = 0.0f, vy = 0.0f, vz = 0.0f;
    longL fx = 0, fy = 0, fz = 0;
    const floatL x = loadL_private(px), y = loadL_private(py), z = loadL_private(pz);
    for (int w = 0; w < path_count; ++w) {
        const int3 n = load3_int(w, space_dims);
        int3 near_lo[LATTICE_LANES], near_hi[LATTICE_LANES];  /* each lane's 3x3x3 cells, clipped to the space */
        int3 lo = n, hi = (int3)(-1);
        int active = 0, actives = 0;
        for (int k = 0; k < lanes; ++k) {
            int3 c;
            if (!cell_of((float3)(px[k], py[k], pz[k]), w, space_lo, space_inv_edge, space_dims, &c)) continue;
            if (!cell_near[cell_index(c, w, space_dims, space_cell_start)]) continue;
            active |= 1 << k;
            ++actives;
            near_lo[k] = most3(c - 1, (int3)(0));
            near_hi[k] = least3(c + 1, n - 1);
            lo = least3(lo, near_lo[k]);
            hi = most3(hi, near_hi[k]);
        }
        if (active == 0) continue;
        if (!windy) {  /* the block's first wind: its velocities, once */
            float qx[LATTICE_LANES], qy[LATTICE_LANES], qz[LATTICE_LANES];
            for (int k = 0; k < LATTICE_LANES; ++k) {
                const float3 v = k < lanes ? load3(i0 + k, particle_vel) : (float3)(0.0f);
                qx[k] = v.x; qy[k] = v.y; qz[k] = v.z;
            }
            vx = loadL_private(qx); vy = loadL_private(qy); vz = loadL_private(qz);
            windy = 1;
        }
        const float reach = path_radius[w] + r_particle;
        const float reach2 = reach * reach;
        const float coupling = path_coupling[w];
        const int3 span = hi - lo + 1;
        if (span.x * span.y * span.z <= 27 * actives) {
            gather_box(lo, hi, active, w, x, y, z, vx, vy, vz, reach2, coupling, space_dims, space_cell_start,
                       cell_start, cell_wind, &fx, &fy, &fz);
            continue;
        }
        for (int k = 0; k < lanes; ++k)
            if (active >> k & 1)
                gather_box(near_lo[k], near_hi[k], 1 << k, w, x, y, z, vx, vy, vz, reach2, coupling, space_dims,
                           space_cell_start, cell_start, cell_wind, &fx, &fy, &fz);
    }
    if (!windy) {
        for (int k = 0; k < lanes; ++k) store3((float3)(0.0f), i0 + k, particle_force_big);
        return;
    }
    long f[3 * LATTICE_LANES];
    store_long_lanesL(fx, fy, fz, f);
    float total = 0.0f;
    int push = 0;
    for (int k = 0; k < lanes; ++k) {
        const float3 force = (float3)(convert_float(f[3 * k]), convert_float(f[3 * k + 1]), convert_float(f[3 * k + 2]))
                             * (1.0f / FORCE_QUANTUM);
        store3(force, i0 + k, particle_force_big);
        total += norm3(force);
        if (k % TREE_PUSH_LANES == TREE_PUSH_LANES - 1 || k == lanes - 1) {  /* 16 lanes: each half, as 2 blocks of 8 */
            if (total > 0.0f) push += convert_int_rte(total * TREE_PUSH_QUANTUM);
            total = 0.0f;
        }
    }
    if (push != 0) atomic_add(&tree_push[tree], push);
}

/* count = P, once a frame: |F_big| of every voxel particle, for the frame's sparse wind-force
 * output; on the host, NumPy's row norms of the 287 MB download took 1.2 s a frame at the paper's
 * 200 trees (a third of the frame's own steps), here a pass of 16 bytes a particle. */
__kernel void collide_force_norm(const int count,
                                 __global const float *particle_force_big,
                                 __global float *particle_force_norm)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    particle_force_norm[i] = norm3(load3(i, particle_force_big));
}
