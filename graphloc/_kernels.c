/*
 * Compiled fast paths of graphloc's per-step work; each mirrors a NumPy/Python reference
 * that the tests hold it to:
 *
 * - check_features: graphloc.measurements.stack_features's validity test;
 * - multipath: graphloc.estimators.kidnap.multipath_candidates on a FeatureStack;
 * - collapse_lines: factors.line_priors.collapse_line_measurements;
 * - line_variable_error: factors.line_variable_factors.stacked_line_variable_error;
 * - associate: graphloc.association.associate, one call per step.
 *
 * associate follows the NumPy reference loop for loop (graphloc/candidates.py, then
 * graphloc/association.py): candidate walls (visible from the predicted position within
 * the range plus a margin, near misses within the margin, one wall per infinite line),
 * candidate concave corners,
 * predicted features with their covariance C = J P J^T (+ J_line C_W J_line^T), the
 * squared Mahalanobis distance d2 = nu^T (C + R)^-1 nu with the angle row wrapped, and
 * nearest-neighbour assignment with the ambiguity test. The Python side checks dtypes
 * and shapes; this file checks buffer sizes, so a wrong call raises instead of reading
 * out of bounds.
 *
 * Built by hatch_build.py; graphloc.native is None without it and the references run.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define PARALLEL_EPS 1e-12 /* graphloc.linemap._PARALLEL_EPS */
#define T_EPS 1e-9         /* graphloc.linemap._T_EPS */

enum { ACCEPTED = 0, GATED = 1, AMBIGUOUS = 2, INVALID = 3 }; /* MatchStatus */

static const double PI = 3.14159265358979323846;
static const double TWO_PI = 6.28318530717958647692;
static const double INV_TWO_PI = 0.15915494309189533577;

typedef struct {
    const double *starts, *edges, *len2, *lines;
    const int64_t *rep;
    Py_ssize_t n_walls;
    const double *corners, *dirs;
    const int64_t *corner_walls;
    Py_ssize_t n_corners;
} Map;

/* factors.lines.wrap_angle: to (-pi, pi], in-range values returned unchanged. */
static double wrap(double a) {
    if (a > -PI && a <= PI) return a;
    double w = a - TWO_PI * ceil(a * INV_TWO_PI - 0.5);
    if (w <= -PI) w += TWO_PI;
    else if (w > PI) w -= TWO_PI;
    return w;
}

/* LineMap._blocked for one sight line o -> t, ignoring walls ex0 and ex1. */
static int blocked(const Map *m, double ox, double oy, double tx, double ty, int64_t ex0,
                   int64_t ex1) {
    const double dx = tx - ox, dy = ty - oy;
    for (Py_ssize_t i = 0; i < m->n_walls; i++) {
        if (i == ex0 || i == ex1) continue;
        const double ex = m->edges[2 * i], ey = m->edges[2 * i + 1];
        const double denom = dx * ey - dy * ex;
        if (!(fabs(denom) > PARALLEL_EPS)) continue;
        const double sx = m->starts[2 * i] - ox, sy = m->starts[2 * i + 1] - oy;
        const double t = (sx * ey - sy * ex) / denom;
        const double u = (sx * dy - sy * dx) / denom;
        if (t > T_EPS && t < 1.0 - T_EPS && u >= -T_EPS && u <= 1.0 + T_EPS) return 1;
    }
    return 0;
}

/* candidates.candidate_walls: ascending indices, one per infinite line. */
static Py_ssize_t candidate_walls(const Map *m, double px, double py, double reach,
                                  double margin, int64_t *out) {
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i < m->n_walls; i++) {
        const double sx = m->starts[2 * i], sy = m->starts[2 * i + 1];
        const double ex = m->edges[2 * i], ey = m->edges[2 * i + 1];
        const double rx = px - sx, ry = py - sy;
        const double u = (rx * ex + ry * ey) / m->len2[i];
        int take = 0;
        if (u >= 0.0 && u <= 1.0) { /* LineMap.visible_walls */
            const double fx = sx + u * ex, fy = sy + u * ey;
            const double dist = hypot(fx - px, fy - py);
            take = dist > 0.0 && dist <= reach && !blocked(m, px, py, fx, fy, i, -1);
        }
        if (!take && margin > 0.0) { /* a near miss: the foot just off the segment */
            const double length = hypot(ex, ey);
            const double along = (rx * ex + ry * ey) / length;
            const double dist = fabs(rx * ey - ry * ex) / length;
            const double off = fmax(-along, along - length);
            take = off > 0.0 && off <= margin && dist > 0.0 && dist <= reach;
        }
        if (!take) continue;
        int dup = 0; /* collinear walls: the lowest index of the line stands for it */
        for (Py_ssize_t j = 0; j < k && !dup; j++) dup = m->rep[out[j]] == m->rep[i];
        if (!dup) out[k++] = i;
    }
    return k;
}

/* LineMap.visible_corners within reach. */
static Py_ssize_t candidate_corners(const Map *m, double px, double py, double reach,
                                    int64_t *out) {
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i < m->n_corners; i++) {
        const double cx = m->corners[2 * i], cy = m->corners[2 * i + 1];
        const double vx = px - cx, vy = py - cy;
        const double dist = hypot(vx, vy);
        const double *u1 = m->dirs + 4 * i, *u2 = m->dirs + 4 * i + 2;
        const double cr = u1[0] * u2[1] - u1[1] * u2[0];
        const double side = (double)((cr > 0.0) - (cr < 0.0));
        const int inside = side * (u1[0] * vy - u1[1] * vx) > 0.0 &&
                           side * (vx * u2[1] - vy * u2[0]) > 0.0;
        if (!(inside && dist > 0.0 && dist <= reach)) continue;
        if (blocked(m, px, py, cx, cy, m->corner_walls[2 * i], m->corner_walls[2 * i + 1]))
            continue;
        out[k++] = i;
    }
    return k;
}

/* C = J P J^T for a 2x3 J (row-major), P 3x3 row-major; out 2x2. */
static void jpjt(const double J[6], const double P[9], double out[4]) {
    double JP[6];
    for (int a = 0; a < 2; a++)
        for (int j = 0; j < 3; j++)
            JP[3 * a + j] = J[3 * a] * P[j] + J[3 * a + 1] * P[3 + j] + J[3 * a + 2] * P[6 + j];
    for (int a = 0; a < 2; a++)
        for (int b = 0; b < 2; b++)
            out[2 * a + b] = JP[3 * a] * J[3 * b] + JP[3 * a + 1] * J[3 * b + 1] +
                             JP[3 * a + 2] * J[3 * b + 2];
}

/* d2 of one innovation against S = R + C (2x2, the mean of the off-diagonals). */
static double mahalanobis(double n0, double n1, const double R[4], const double C[4]) {
    const double a = R[0] + C[0];
    const double b = 0.5 * ((R[1] + R[2]) + (C[1] + C[2]));
    const double d = R[3] + C[3];
    const double det = a * d - b * b;
    if (!(det > 0.0)) return INFINITY; /* a singular S explains nothing */
    const double d2 = (d * n0 * n0 - 2.0 * b * n0 * n1 + a * n1 * n1) / det;
    return d2 == d2 ? d2 : INFINITY; /* NaN explains nothing either */
}

/* Nearest and second-nearest over one row; assigns the row's status. */
static void assign(const double *d2, Py_ssize_t n_cand, double gate, double margin,
                   int8_t *status, double *nearest, Py_ssize_t *best_col) {
    double best = INFINITY, second = INFINITY;
    Py_ssize_t col = 0;
    for (Py_ssize_t j = 0; j < n_cand; j++) {
        if (d2[j] < best) {
            second = best;
            best = d2[j];
            col = j;
        } else if (d2[j] < second) {
            second = d2[j];
        }
    }
    *best_col = col;
    *nearest = n_cand ? best : INFINITY;
    if (!(n_cand && best < gate)) {
        *status = GATED;
    } else if (n_cand > 1 && second < gate && second - best < margin) {
        *status = AMBIGUOUS;
    } else {
        *status = ACCEPTED;
    }
}

/* A step's measurements and the gate, as associate reads them. */
typedef struct {
    const double *z, *R;  /* (n, 2), (n, 2, 2) */
    const uint8_t *bad;   /* (n,) invalid rows */
    double gate, margin;  /* gate on d2, ambiguity margin */
} Rows;

/* Per-row outcomes and the accepted matches, as associate writes them. */
typedef struct {
    int8_t *status;
    double *nearest, *d2;
    int64_t *rows, *map_index;
    Py_ssize_t n_match;
} Outcome;

/* Rows [r0, r1) against k predicted candidates zp (k, 2) with covariances C (k, 2, 2);
 * angle_row: the first coordinate is an angle (walls), its innovation wrapped. */
static void gate_rows(const Rows *g, Py_ssize_t r0, Py_ssize_t r1, int angle_row,
                      const double *zp, const double *C, const int64_t *cand, Py_ssize_t k,
                      double *row, Outcome *out) {
    Py_ssize_t col;
    for (Py_ssize_t r = r0; r < r1; r++) {
        if (g->bad[r]) {
            out->status[r] = INVALID;
            out->nearest[r] = INFINITY;
            continue;
        }
        for (Py_ssize_t j = 0; j < k; j++) {
            const double n0 = g->z[2 * r] - zp[2 * j];
            row[j] = mahalanobis(angle_row ? wrap(n0) : n0, g->z[2 * r + 1] - zp[2 * j + 1],
                                 g->R + 4 * r, C + 4 * j);
        }
        assign(row, k, g->gate, g->margin, out->status + r, out->nearest + r, &col);
        if (out->status[r] == ACCEPTED) {
            out->rows[out->n_match] = r;
            out->map_index[out->n_match] = cand[col];
            out->d2[out->n_match++] = out->nearest[r];
        }
    }
}

static int need_in(const char *fn, Py_buffer *b, Py_ssize_t count, Py_ssize_t itemsize,
                   const char *name) {
    if (b->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: %s has %zd bytes, expected %zd", fn, name,
                     b->len, count * itemsize);
        return 0;
    }
    return 1;
}

static PyObject *associate(PyObject *self, PyObject *args) {
    double x, y, th, reach, margin, gate, amb;
    Py_ssize_t n_walls_rows;
    Py_buffer P, z, R, invalid, starts, edges, len2, lines, rep, corners, dirs, cwalls;
    Py_buffer st_out, near_out, rows_out, map_out, d2_out;
    PyObject *c_line_obj;
    memset(&P, 0, sizeof(Py_buffer));
    if (!PyArg_ParseTuple(args, "dddy*y*y*y*ny*y*y*y*y*y*y*y*ddddOw*w*w*w*w*", &x, &y, &th, &P,
                          &z, &R, &invalid, &n_walls_rows, &starts, &edges, &len2, &lines, &rep,
                          &corners, &dirs, &cwalls, &reach, &margin, &gate, &amb, &c_line_obj,
                          &st_out, &near_out, &rows_out, &map_out, &d2_out))
        return NULL;
    Py_buffer *bufs[] = {&P,     &z,    &R,      &invalid, &starts,  &edges,    &len2,
                         &lines, &rep,  &corners, &dirs,   &cwalls,  &st_out,   &near_out,
                         &rows_out, &map_out, &d2_out};
    const int n_bufs = (int)(sizeof(bufs) / sizeof(bufs[0]));
    PyObject *result = NULL;
    double *work = NULL;
    int64_t *cand = NULL;
    Py_buffer c_line;
    int have_c_line = 0;

    const Py_ssize_t n = invalid.len;
    const Py_ssize_t W = len2.len / 8;
    const Py_ssize_t M = corners.len / 16;
    if (!(need_in("associate", &P, 9, 8, "P") && need_in("associate", &z, 2 * n, 8, "z") && need_in("associate", &R, 4 * n, 8, "R") &&
          need_in("associate", &starts, 2 * W, 8, "starts") && need_in("associate", &edges, 2 * W, 8, "edges") &&
          need_in("associate", &lines, 2 * W, 8, "lines") && need_in("associate", &rep, W, 8, "rep") &&
          need_in("associate", &dirs, 4 * M, 8, "dirs") && need_in("associate", &cwalls, 2 * M, 8, "corner_walls") &&
          need_in("associate", &st_out, n, 1, "status") && need_in("associate", &near_out, n, 8, "nearest") &&
          need_in("associate", &rows_out, n, 8, "rows") && need_in("associate", &map_out, n, 8, "map_index") &&
          need_in("associate", &d2_out, n, 8, "d2")))
        goto done;
    if (n_walls_rows < 0 || n_walls_rows > n) {
        PyErr_SetString(PyExc_ValueError, "associate: n_walls out of range");
        goto done;
    }
    if (c_line_obj != Py_None) {
        if (PyObject_GetBuffer(c_line_obj, &c_line, PyBUF_SIMPLE) < 0) goto done;
        have_c_line = 1;
        if (!need_in("associate", &c_line, 4, 8, "C_line")) goto done;
    }

    const Map m = {starts.buf, edges.buf, len2.buf, lines.buf, rep.buf, W,
                   corners.buf, dirs.buf, cwalls.buf, M};
    const double *Pm = P.buf, *zm = z.buf, *Rm = R.buf;
    const uint8_t *bad = invalid.buf;
    int8_t *status = st_out.buf;
    double *nearest = near_out.buf, *d2o = d2_out.buf;
    int64_t *rows = rows_out.buf, *mapi = map_out.buf;
    const Py_ssize_t n_corner_rows = n - n_walls_rows;
    const Py_ssize_t n_cand_max = W > M ? W : M;

    cand = PyMem_Malloc(sizeof(int64_t) * (n_cand_max + 1));
    /* per candidate: predicted z (2), C (4); then one row of d2 */
    work = PyMem_Malloc(sizeof(double) * (7 * n_cand_max + 1));
    if (!cand || !work) {
        PyErr_NoMemory();
        goto done;
    }
    double *zp = work, *C = work + 2 * n_cand_max, *row = work + 6 * n_cand_max;
    const Rows g = {zm, Rm, bad, gate, amb};
    Outcome out = {status, nearest, d2o, rows, mapi, 0};

    /* ---- walls: rows [0, n_walls_rows) against the candidate walls */
    if (n_walls_rows) {
        const Py_ssize_t k = candidate_walls(&m, x, y, reach, margin, cand);
        for (Py_ssize_t j = 0; j < k; j++) { /* factors.lines.predict_lines */
            const double aw = m.lines[2 * cand[j]], rw = m.lines[2 * cand[j] + 1];
            const double ca = cos(aw), sa = sin(aw);
            const double rho = rw - x * ca - y * sa;
            const double sign = copysign(1.0, rho);
            const double rel = aw - th;
            const double c = sign * cos(rel), s = sign * sin(rel);
            double alpha = atan2(s, c);
            if (alpha <= -PI) alpha = PI;
            zp[2 * j] = alpha;
            zp[2 * j + 1] = sign * rho;
            const double J[6] = {0.0, 0.0, -1.0, -c, -s, 0.0};
            jpjt(J, Pm, C + 4 * j);
            if (have_c_line) { /* + J_line C_W J_line^T */
                const double *Cw = c_line.buf;
                const double l10 = sign * (x * sa - y * ca), l11 = sign;
                const double JC[4] = {Cw[0], Cw[1], l10 * Cw[0] + l11 * Cw[2],
                                      l10 * Cw[1] + l11 * Cw[3]};
                C[4 * j] += JC[0];
                C[4 * j + 1] += JC[0] * l10 + JC[1] * l11;
                C[4 * j + 2] += JC[2];
                C[4 * j + 3] += JC[2] * l10 + JC[3] * l11;
            }
        }
        gate_rows(&g, 0, n_walls_rows, 1, zp, C, cand, k, row, &out);
    }
    /* ---- corners: rows [n_walls_rows, n) against the visible concave corners */
    if (n_corner_rows) {
        const Py_ssize_t k = candidate_corners(&m, x, y, reach, cand);
        const double ct = cos(th), st = sin(th);
        for (Py_ssize_t j = 0; j < k; j++) { /* factors.corners.predict_corners */
            const double dx = m.corners[2 * cand[j]] - x, dy = m.corners[2 * cand[j] + 1] - y;
            const double z0 = ct * dx + st * dy, z1 = -st * dx + ct * dy;
            zp[2 * j] = z0;
            zp[2 * j + 1] = z1;
            const double J[6] = {-1.0, 0.0, z1, 0.0, -1.0, -z0};
            jpjt(J, Pm, C + 4 * j);
        }
        gate_rows(&g, n_walls_rows, n, 0, zp, C, cand, k, row, &out);
    }
    result = PyLong_FromSsize_t(out.n_match);

done:
    PyMem_Free(cand);
    PyMem_Free(work);
    if (have_c_line) PyBuffer_Release(&c_line);
    for (int i = 0; i < n_bufs; i++)
        if (bufs[i]->obj) PyBuffer_Release(bufs[i]);
    return result;
}


/* ------------------------------------------------------------------ check_features */
static PyObject *check_features(PyObject *self, PyObject *args) {
    Py_buffer z, R, out;
    if (!PyArg_ParseTuple(args, "y*y*w*", &z, &R, &out)) return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = out.len;
    if (need_in("check_features", &z, 2 * n, 8, "z") && need_in("check_features", &R, 4 * n, 8, "R")) {
        const double *zm = z.buf, *Rm = R.buf;
        uint8_t *bad = out.buf;
        for (Py_ssize_t i = 0; i < n; i++) {
            const double a = Rm[4 * i], b = Rm[4 * i + 1], c = Rm[4 * i + 2], d = Rm[4 * i + 3];
            /* positive definite (a 2x2: a > 0, det > 0), symmetric up to rounding, finite */
            const int ok = a > 0.0 && a * d - b * c > 0.0 && fabs(b - c) <= 1e-9 * (a + d) &&
                           isfinite(zm[2 * i]) && isfinite(zm[2 * i + 1]) && isfinite(a) &&
                           isfinite(b) && isfinite(c) && isfinite(d);
            bad[i] = (uint8_t)!ok;
        }
        Py_INCREF(Py_None);
        result = Py_None;
    }
    PyBuffer_Release(&z);
    PyBuffer_Release(&R);
    PyBuffer_Release(&out);
    return result;
}

/* ------------------------------------------------------------------ multipath */
static PyObject *multipath(PyObject *self, PyObject *args) {
    Py_buffer z, R, invalid, out;
    Py_ssize_t nw;
    double min_extra;
    if (!PyArg_ParseTuple(args, "y*y*y*ndw*", &z, &R, &invalid, &nw, &min_extra, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = invalid.len;
    if (need_in("multipath", &z, 2 * n, 8, "z") && need_in("multipath", &R, 4 * n, 8, "R") && need_in("multipath", &out, n, 1, "out") &&
        nw >= 0 && nw <= n) {
        const double *zm = z.buf, *Rm = R.buf;
        const uint8_t *bad = invalid.buf;
        uint8_t *hit = out.buf;
        const double two_pi = 2.0 * PI; /* as 2 * np.pi */
        for (Py_ssize_t i = 0; i < n; i++) hit[i] = 0;
        for (Py_ssize_t i = 0; i < nw; i++) {
            if (bad[i]) continue;
            const double tol = 3.0 * sqrt(Rm[4 * i]);
            for (Py_ssize_t j = 0; j < nw && !hit[i]; j++) {
                if (j == i || bad[j]) continue;
                /* bearing of j relative to i wrapped to [-pi, pi), as np.remainder */
                double r = fmod(zm[2 * j] - zm[2 * i] + PI, two_pi);
                if (r != 0.0 && r < 0.0) r += two_pi;
                const double dphi = fabs(r - PI);
                if (dphi < tol && zm[2 * j + 1] < zm[2 * i + 1] - min_extra) hit[i] = 1;
            }
        }
        Py_INCREF(Py_None);
        result = Py_None;
    } else if (!PyErr_Occurred()) {
        PyErr_SetString(PyExc_ValueError, "multipath: n_walls out of range");
    }
    PyBuffer_Release(&z);
    PyBuffer_Release(&R);
    PyBuffer_Release(&invalid);
    PyBuffer_Release(&out);
    return result;
}

/* ------------------------------------------------------------------ collapse_lines */
static PyObject *collapse_lines(PyObject *self, PyObject *args) {
    double x, y;
    Py_buffer lines, z, cov;
    if (!PyArg_ParseTuple(args, "ddy*y*y*", &x, &y, &lines, &z, &cov)) return NULL;
    PyObject *result = NULL;
    const Py_ssize_t k = lines.len / 16;
    if (need_in("collapse_lines", &lines, 2 * k, 8, "lines") && need_in("collapse_lines", &z, 2 * k, 8, "z") &&
        need_in("collapse_lines", &cov, 4 * k, 8, "covariances")) {
        const double *L = lines.buf, *Z = z.buf, *C = cov.buf;
        double a00 = 0.0, a01 = 0.0, a11 = 0.0, r0 = 0.0, r1 = 0.0;
        double anchor = 0.0, w_sum = 0.0, off_sum = 0.0;
        if (k == 0) {
            PyErr_SetString(PyExc_ValueError, "no lines to collapse");
            goto release;
        }
        int ok = 1;
        for (Py_ssize_t i = 0; i < k && ok; i++) {
            const double var_phi = C[4 * i], var_r = C[4 * i + 3];
            if (!(var_phi > 0.0 && var_r > 0.0) || C[4 * i + 1] != 0.0 || C[4 * i + 2] != 0.0) {
                ok = 0;
                break;
            }
            double a_w = L[2 * i], rho_w = L[2 * i + 1];
            double nx = cos(a_w), ny = sin(a_w);
            if (copysign(1.0, rho_w - x * nx - y * ny) < 0.0) { /* the robot's side */
                nx = -nx;
                ny = -ny;
                rho_w = -rho_w;
                a_w = a_w + PI;
            }
            const double c = rho_w - Z[2 * i + 1];
            const double theta_star = a_w - Z[2 * i];
            const double w = 1.0 / var_r;
            a00 += w * nx * nx;
            a01 += w * nx * ny;
            a11 += w * ny * ny;
            r0 += w * c * nx;
            r1 += w * c * ny;
            if (i == 0) anchor = theta_star;
            w_sum += 1.0 / var_phi;
            off_sum += (1.0 / var_phi) * wrap(theta_star - anchor);
        }
        if (ok) {
            result = Py_BuildValue("(ddddddd)", a00, a01, a11, r0, r1,
                                   anchor + off_sum / w_sum, w_sum);
        } else if (!PyErr_Occurred()) {
            PyErr_SetString(PyExc_ValueError,
                            "line priors need diagonal covariances with positive variances");
        }
    }
release:
    PyBuffer_Release(&lines);
    PyBuffer_Release(&z);
    PyBuffer_Release(&cov);
    return result;
}

/* -------------------------------------------------------------- line_variable_error */
#define MIN_CORNER_DET 0.05 /* factors.corner_factors.MIN_CORNER_DET */

/* Whitened rows of one measurement block: e = sw S r, H = sw S J (J with cols columns). */
static void whiten(const double *S, double sw, const double r[2], const double *J0,
                   const double *J1, int cols, double *e, double *H0, double *H1) {
    const double a = sw * S[0], b = sw * S[1], c = sw * S[2], d = sw * S[3];
    e[0] = a * r[0] + b * r[1];
    e[1] = c * r[0] + d * r[1];
    for (int j = 0; j < cols; j++) {
        H0[j] = a * J0[j] + b * J1[j];
        H1[j] = c * J0[j] + d * J1[j];
    }
}

/* sqrt of the kernel's IRLS weight at the unweighted whitened block S r. */
static double kernel_sqrt_weight(const double *S, const double r[2], int kernel, double k) {
    if (kernel == 0) return 1.0;
    const double e0 = S[0] * r[0] + S[1] * r[1], e1 = S[2] * r[0] + S[3] * r[1];
    const double sq = e0 * e0 + e1 * e1;
    const double w = kernel == 1 ? k / fmax(sqrt(sq), k) : 1.0 / (1.0 + sq * (1.0 / (k * k)));
    return sqrt(w);
}

static PyObject *line_variable_error(PyObject *self, PyObject *args) {
    double x, y, th, param;
    int kernel;
    Py_buffer lines, li, z, S, ci, zc, Sc, e_out, hp_out, hl_out;
    if (!PyArg_ParseTuple(args, "dddy*y*y*y*y*y*y*idw*w*w*", &x, &y, &th, &lines, &li, &z, &S,
                          &ci, &zc, &Sc, &kernel, &param, &e_out, &hp_out, &hl_out))
        return NULL;
    Py_buffer *bufs[] = {&lines, &li, &z, &S, &ci, &zc, &Sc, &e_out, &hp_out, &hl_out};
    const Py_ssize_t q = lines.len / 16, k = li.len / 8, m = ci.len / 16, n = 2 * (k + m);
    PyObject *result = NULL;
    if (!(need_in("line_variable_error", &z, 2 * k, 8, "z") &&
          need_in("line_variable_error", &S, 4 * k, 8, "sqrt_info") &&
          need_in("line_variable_error", &zc, 2 * m, 8, "z_corners") &&
          need_in("line_variable_error", &Sc, 4 * m, 8, "sqrt_info_c") &&
          need_in("line_variable_error", &e_out, n, 8, "out_e") &&
          need_in("line_variable_error", &hp_out, 3 * n, 8, "out_H_pose") &&
          need_in("line_variable_error", &hl_out, 2 * n * q, 8, "out_H_lines")))
        goto release;
    const double *L = lines.buf, *Z = z.buf, *SI = S.buf, *ZC = zc.buf, *SC = Sc.buf;
    const int64_t *LI = li.buf, *CI = ci.buf;
    double *E = e_out.buf, *HP = hp_out.buf, *HL = hl_out.buf;
    for (Py_ssize_t i = 0; i < k; i++) {
        if (LI[i] < 0 || LI[i] >= q) goto bad_index;
    }
    for (Py_ssize_t i = 0; i < 2 * m; i++) {
        if (CI[i] < 0 || CI[i] >= q) goto bad_index;
    }
    memset(HL, 0, (size_t)(2 * n * q) * sizeof(double));
    /* Lines: factors.lines.predict_lines and line_residual. */
    for (Py_ssize_t i = 0; i < k; i++) {
        const Py_ssize_t j = LI[i];
        const double a_w = L[2 * j], ca = cos(a_w), sa = sin(a_w);
        const double rho = L[2 * j + 1] - x * ca - y * sa;
        const double sign = copysign(1.0, rho);
        const double rel = a_w - th, c = sign * cos(rel), s = sign * sin(rel);
        double alpha = atan2(s, c);
        if (alpha <= -PI) alpha = PI;
        const double r[2] = {wrap(alpha - Z[2 * i]), sign * rho - Z[2 * i + 1]};
        const double jp0[3] = {0.0, 0.0, -1.0}, jp1[3] = {-c, -s, 0.0};
        const double jl0[2] = {1.0, 0.0}, jl1[2] = {sign * (x * sa - y * ca), sign};
        const double sw = kernel_sqrt_weight(SI + 4 * i, r, kernel, param);
        double *hl = HL + (j * n + 2 * i) * 2;
        whiten(SI + 4 * i, sw, r, jp0, jp1, 3, E + 2 * i, HP + 6 * i, HP + 6 * i + 3);
        double e_dummy[2];
        whiten(SI + 4 * i, sw, r, jl0, jl1, 2, e_dummy, hl, hl + 2);
    }
    /* Corners: corners_from_lines, then factors.corners.predict_corners. */
    const double ct = cos(th), st = sin(th);
    for (Py_ssize_t i = 0; i < m; i++) {
        const Py_ssize_t ja = CI[2 * i], jb = CI[2 * i + 1], row = 2 * (k + i);
        const double a1 = L[2 * ja], r1 = L[2 * ja + 1], a2 = L[2 * jb], r2 = L[2 * jb + 1];
        const double c1 = cos(a1), s1 = sin(a1), c2 = cos(a2), s2 = sin(a2);
        const double det = c1 * s2 - s1 * c2;
        double r[2] = {0.0, 0.0}, jp0[3] = {0.0, 0.0, 0.0}, jp1[3] = {0.0, 0.0, 0.0};
        double ja0[2] = {0.0, 0.0}, ja1[2] = {0.0, 0.0}, jb0[2] = {0.0, 0.0}, jb1[2] = {0.0, 0.0};
        if (fabs(det) >= MIN_CORNER_DET) { /* else: parallel in this iterate, no information */
            const double inv_det = 1.0 / det;
            const double u0 = s2 * inv_det, u1 = -c2 * inv_det; /* A^-1 e1 */
            const double v0 = -s1 * inv_det, v1 = c1 * inv_det; /* A^-1 e2 */
            const double p0 = u0 * r1 + v0 * r2, p1 = u1 * r1 + v1 * r2;
            const double m1p = -s1 * p0 + c1 * p1, m2p = -s2 * p0 + c2 * p1;
            const double dx = p0 - x, dy = p1 - y;
            const double z0 = ct * dx + st * dy, z1 = -st * dx + ct * dy;
            r[0] = z0 - ZC[2 * i];
            r[1] = z1 - ZC[2 * i + 1];
            jp0[0] = -1.0, jp0[2] = z1;
            jp1[1] = -1.0, jp1[2] = -z0;
            /* J_point = R(th)^T times dp/d[alpha, rho] of each line. */
            const double P1[2][2] = {{-u0 * m1p, u0}, {-u1 * m1p, u1}};
            const double P2[2][2] = {{-v0 * m2p, v0}, {-v1 * m2p, v1}};
            for (int col = 0; col < 2; col++) {
                ja0[col] = ct * P1[0][col] + st * P1[1][col];
                ja1[col] = -st * P1[0][col] + ct * P1[1][col];
                jb0[col] = ct * P2[0][col] + st * P2[1][col];
                jb1[col] = -st * P2[0][col] + ct * P2[1][col];
            }
        }
        const double *Si = SC + 4 * i;
        const double sw = kernel_sqrt_weight(Si, r, kernel, param);
        double e_dummy[2];
        whiten(Si, sw, r, jp0, jp1, 3, E + row, HP + 3 * row, HP + 3 * row + 3);
        double *ha = HL + (ja * n + row) * 2, *hb = HL + (jb * n + row) * 2;
        whiten(Si, sw, r, ja0, ja1, 2, e_dummy, ha, ha + 2);
        whiten(Si, sw, r, jb0, jb1, 2, e_dummy, hb, hb + 2);
    }
    result = Py_None;
    Py_INCREF(result);
    goto release;
bad_index:
    PyErr_SetString(PyExc_ValueError, "line_variable_error: a line index is out of range");
release:
    for (size_t b = 0; b < sizeof(bufs) / sizeof(bufs[0]); b++) PyBuffer_Release(bufs[b]);
    return result;
}

static PyMethodDef methods[] = {
    {"associate", associate, METH_VARARGS,
     "associate(x, y, th, P, z, R, invalid, n_wall_rows, starts, edges, len2, lines, rep, "
     "corners, corner_dirs, corner_walls, reach_m, margin_m, gate_d2, ambiguity_margin, "
     "C_line_or_None, out_status, out_nearest, out_rows, out_map_index, out_d2) -> n_matches"},
    {"check_features", check_features, METH_VARARGS,
     "check_features(z, R, out_invalid): flag rows that are not finite or not SPD"},
    {"multipath", multipath, METH_VARARGS,
     "multipath(z, R, invalid, n_wall_rows, min_extra_m, out): rows with a nearer echo"},
    {"collapse_lines", collapse_lines, METH_VARARGS,
     "collapse_lines(x, y, lines, z, cov) -> (M00, M01, M11, r0, r1, theta_bar, w_sum)"},
    {"line_variable_error", line_variable_error, METH_VARARGS,
     "line_variable_error(x, y, th, lines, line_index, z, S, corner_index, z_corners, S_c, "
     "kernel, param, out_e, out_H_pose, out_H_lines): the stacked factor of line variables"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "Compiled fast paths of graphloc's per-step work.", -1, methods};

/* graphloc.native refuses a build whose API differs from the Python side's (a stale .so). */
#define API_VERSION 2

PyMODINIT_FUNC PyInit__kernels(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "API_VERSION", API_VERSION) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
