/* The CPU backend's force loop (siloflow.engine.cpu._forces_loop) for the linear law and the flat
 * silo (cylinder + plate), written once in plain C as a yardstick: same arrays, same layout, same
 * arithmetic, one thread. A benchmark only (benchmarks/force_loop_c.py), not part of the package.
 *
 *   gcc -O3 -march=native -shared -fPIC force_loop.c -o force_loop.so -lm
 */
#include <math.h>
#include <stdint.h>

enum { K_N, GAMMA_N, K_T, GAMMA_T, MU, LAW };
enum { HAS_CYLINDER, CYLINDER_RADIUS, CYLINDER_BOTTOM, HAS_PLATE, PLATE_HOLE, PLATE_OUTER };

typedef struct { double f[9]; } Force;  /* F (3), F_t (3), new spring (3) */

static inline Force contact_force(double nx, double ny, double nz, double overlap, double vrx, double vry,
                                  double vrz, double xix, double xiy, double xiz, const double *law,
                                  double spring_dt, int clamp) {
    double k_n = law[K_N], gamma_n = law[GAMMA_N], k_t = law[K_T], gamma_t = law[GAMMA_T], mu = law[MU];
    double vn = vrx * nx + vry * ny + vrz * nz;
    double fn = k_n * overlap - gamma_n * vn;
    if (clamp && fn < 0.0) fn = 0.0;
    double vtx = vrx - vn * nx, vty = vry - vn * ny, vtz = vrz - vn * nz;
    double xi_n = xix * nx + xiy * ny + xiz * nz;
    double old_len2 = xix * xix + xiy * xiy + xiz * xiz;
    double px = xix - xi_n * nx, py = xiy - xi_n * ny, pz = xiz - xi_n * nz;
    double new_len2 = px * px + py * py + pz * pz;
    if (new_len2 > 0.0) {
        double scale = sqrt(old_len2 / new_len2);
        px *= scale; py *= scale; pz *= scale;
    } else {
        px = py = pz = 0.0;
    }
    double sx = px + vtx * spring_dt, sy = py + vty * spring_dt, sz = pz + vtz * spring_dt;
    double ft_max = mu * fabs(fn);
    double ftx = -k_t * sx - gamma_t * vtx, fty = -k_t * sy - gamma_t * vty, ftz = -k_t * sz - gamma_t * vtz;
    double ft2 = ftx * ftx + fty * fty + ftz * ftz;
    if (ft2 > ft_max * ft_max) {
        double cap = ft_max / sqrt(ft2);
        ftx *= cap; fty *= cap; ftz *= cap;
        if (k_t > 0.0) {
            sx = -(ftx + gamma_t * vtx) / k_t; sy = -(fty + gamma_t * vty) / k_t; sz = -(ftz + gamma_t * vtz) / k_t;
        } else {
            sx = sy = sz = 0.0;
        }
    }
    Force r = {{fn * nx + ftx, fn * ny + fty, fn * nz + ftz, ftx, fty, ftz, sx, sy, sz}};
    return r;
}

/* relative velocity at the contact point, lever arm a_i = -(r_i - δ/2) n */
static inline void kinematics(double nx, double ny, double nz, double overlap, double ri, double rj,
                              const double *vi, const double *wi, const double *vj, const double *wj,
                              double *a, double *u) {
    double arm_i = -(ri - 0.5 * overlap), arm_j = rj - 0.5 * overlap;
    double aix = arm_i * nx, aiy = arm_i * ny, aiz = arm_i * nz;
    double ajx = arm_j * nx, ajy = arm_j * ny, ajz = arm_j * nz;
    u[0] = vi[0] + (wi[1] * aiz - wi[2] * aiy) - (vj[0] + (wj[1] * ajz - wj[2] * ajy));
    u[1] = vi[1] + (wi[2] * aix - wi[0] * aiz) - (vj[1] + (wj[2] * ajx - wj[0] * ajz));
    u[2] = vi[2] + (wi[0] * aiy - wi[1] * aix) - (vj[2] + (wj[0] * ajy - wj[1] * ajx));
    a[0] = aix; a[1] = aiy; a[2] = aiz;
}

/* (δ, n) of the wall `wall` (0 cylinder, 1 plate); δ = -1: no contact */
static inline double wall_geometry(int wall, const double *x, double r, const double *walls, double *n) {
    double rho = sqrt(x[0] * x[0] + x[1] * x[1]);
    if (wall == 0) {
        if (walls[HAS_CYLINDER] == 0.0) return -1.0;
        double overlap = r - (walls[CYLINDER_RADIUS] - rho);
        if (overlap <= 0.0 || rho == 0.0 || x[2] < walls[CYLINDER_BOTTOM]) return -1.0;
        n[0] = -x[0] / rho; n[1] = -x[1] / rho; n[2] = 0.0;
        return overlap;
    }
    if (walls[HAS_PLATE] == 0.0 || rho > walls[PLATE_OUTER]) return -1.0;
    double hole = walls[PLATE_HOLE];
    if (rho >= hole) {
        double overlap = r - fabs(x[2]);
        if (overlap <= 0.0) return -1.0;
        n[0] = 0.0; n[1] = 0.0; n[2] = x[2] >= 0.0 ? 1.0 : -1.0;
        return overlap;
    }
    double edge = hole - rho, distance = sqrt(edge * edge + x[2] * x[2]), overlap = r - distance;
    if (overlap <= 0.0 || distance == 0.0) return -1.0;
    if (rho > 0.0) {
        double radial = (rho - hole) / rho;
        n[0] = radial * x[0] / distance; n[1] = radial * x[1] / distance; n[2] = x[2] / distance;
    } else {
        n[0] = 0.0; n[1] = 0.0; n[2] = x[2] >= 0.0 ? 1.0 : -1.0;
    }
    return overlap;
}

static inline void add_contact(double *sum, const double *a, const Force *f) {
    sum[0] += f->f[0]; sum[1] += f->f[1]; sum[2] += f->f[2];
    sum[3] += a[1] * f->f[5] - a[2] * f->f[4];
    sum[4] += a[2] * f->f[3] - a[0] * f->f[5];
    sum[5] += a[0] * f->f[4] - a[1] * f->f[3];
}

/* One force evaluation over the first n slots, rows in slot order; springs advanced by spring_dt
 * and stored (history slot q = neighbour q). Returns the number of touching pairs. */
int64_t forces(int64_t n, int64_t cap, const double *pos, const double *vel, const double *omega,
               const int32_t *species, const int32_t *ids, const int32_t *nbr, const int32_t *nbr_count,
               int32_t *hist_partner, double *hist_xi, double *wall_xi, int64_t n_species, const double *radius,
               const double *mass, const double *pair_law, const double *wall_law, const double *walls,
               const double *gravity, double spring_dt, int clamp, double *force, double *torque) {
    int64_t touching = 0;
    for (int64_t i = 0; i < n; i++) {
        double m = mass[species[i]];
        for (int d = 0; d < 3; d++) { force[3 * i + d] = m * gravity[d]; torque[3 * i + d] = 0.0; }
    }
    for (int64_t i = 0; i < n; i++) {
        int si = species[i];
        double ri = radius[si];
        const double *xi = pos + 3 * i, *vi = vel + 3 * i, *wi = omega + 3 * i;
        double sum[6] = {0, 0, 0, 0, 0, 0};
        for (int64_t q = 0; q < nbr_count[i]; q++) {
            int64_t j = nbr[i * cap + q];
            int sj = species[j];
            double rj = radius[sj], rs = ri + rj;
            double dx = xi[0] - pos[3 * j], dy = xi[1] - pos[3 * j + 1], dz = xi[2] - pos[3 * j + 2];
            double d2 = dx * dx + dy * dy + dz * dz;
            double *spring = hist_xi + 3 * (i * cap + q);
            if (d2 >= rs * rs) {
                hist_partner[i * cap + q] = -1;
                spring[0] = spring[1] = spring[2] = 0.0;
                continue;
            }
            touching++;
            double d = sqrt(d2), inv_d = 1.0 / d;
            double nx = dx * inv_d, ny = dy * inv_d, nz = dz * inv_d, overlap = rs - d;
            double a[3], u[3];
            kinematics(nx, ny, nz, overlap, ri, rj, vi, wi, vel + 3 * j, omega + 3 * j, a, u);
            Force f = contact_force(nx, ny, nz, overlap, u[0], u[1], u[2], spring[0], spring[1], spring[2],
                                    pair_law + (si * n_species + sj) * LAW, spring_dt, clamp);
            add_contact(sum, a, &f);
            double arm = rj - 0.5 * overlap, bx = arm * nx, by = arm * ny, bz = arm * nz;
            force[3 * j] -= f.f[0]; force[3 * j + 1] -= f.f[1]; force[3 * j + 2] -= f.f[2];
            torque[3 * j] -= by * f.f[5] - bz * f.f[4];
            torque[3 * j + 1] -= bz * f.f[3] - bx * f.f[5];
            torque[3 * j + 2] -= bx * f.f[4] - by * f.f[3];
            hist_partner[i * cap + q] = ids[j];
            spring[0] = f.f[6]; spring[1] = f.f[7]; spring[2] = f.f[8];
        }
        for (int wall = 0; wall < 2; wall++) {
            double nrm[3], *spring = wall_xi + 3 * (2 * i + wall);
            double overlap = wall_geometry(wall, xi, ri, walls, nrm);
            if (overlap > 0.0) {
                double a[3], u[3], zero[3] = {0, 0, 0};
                kinematics(nrm[0], nrm[1], nrm[2], overlap, ri, 0.0, vi, wi, zero, zero, a, u);
                Force f = contact_force(nrm[0], nrm[1], nrm[2], overlap, u[0], u[1], u[2], spring[0], spring[1],
                                        spring[2], wall_law + (wall * n_species + si) * LAW, spring_dt, clamp);
                add_contact(sum, a, &f);
                spring[0] = f.f[6]; spring[1] = f.f[7]; spring[2] = f.f[8];
            } else {
                spring[0] = spring[1] = spring[2] = 0.0;
            }
        }
        for (int d = 0; d < 3; d++) { force[3 * i + d] += sum[d]; torque[3 * i + d] += sum[3 + d]; }
    }
    return touching;
}
