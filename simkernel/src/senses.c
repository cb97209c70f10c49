/* What a simulated robot perceives (sim_hal/sensing.py): frames and the exact silence checks.
 *
 * senses_frame builds the very SensorFrame Senses.frame builds (the same NamedTuple types,
 * the module's shared constants CLEAR, NOTHING, DARK_FLOOR and NO_LANDMARKS where Python
 * uses them, the same Kind members); senses_silent is Senses.silent.
 */
#include <math.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_senses)

PyObject *make_tuple(PyTypeObject *type, Py_ssize_t n, PyObject **items)
{
    Py_ssize_t j;
    PyObject *t = type->tp_alloc(type, n);
    if (t == NULL) {
        for (j = 0; j < n; j++)
            Py_XDECREF(items[j]);
        return NULL;
    }
    for (j = 0; j < n; j++) {
        if (items[j] == NULL) {
            Py_DECREF(t);
            for (; j < n; j++)
                Py_XDECREF(items[j]);
            return NULL;
        }
        PyTuple_SET_ITEM(t, j, items[j]);
    }
    return t;
}

/* _facing: bits of the rays within acos(ratio) (and a margin) of ``normal`` */
static long facing(Kernel *k, double th, double normal, double ratio)
{
    double half = acos(ratio) + 1e-7;
    long lo = (long)ceil((normal - th - half) / k->sector);
    long hi = (long)floor((normal - th + half) / k->sector);
    long bits = 0, j;
    for (j = lo; j <= hi; j++)
        bits |= 1L << py_imod(j, 8);
    return bits;
}

/* Senses._walls: per sensor in ``mask``, the wall its ray meets within r_col of the surface.
 * Returns 1 and fills kind/range for the sensors that meet one (the others keep theirs), or
 * 0 when none does (Python's None). */
static int walls(Kernel *k, double x, double y, double th, long mask, int *kind, double *range)
{
    double r = k->radius, limit = r + k->r_col, width = k->width, height = k->height;
    long rays = 0;
    int near_x = 0, near_y = 0, found = 0, j;
    if (x <= limit) {
        rays |= facing(k, th, k->pi, x / limit);
        near_x = 1;
    }
    if (width - x <= limit) {
        rays |= facing(k, th, 0.0, (width - x) / limit);
        near_x = 1;
    }
    if (y <= limit) {
        rays |= facing(k, th, -k->half_pi, y / limit);
        near_y = 1;
    }
    if (height - y <= limit) {
        rays |= facing(k, th, k->half_pi, (height - y) / limit);
        near_y = 1;
    }
    rays &= mask;
    if (!rays)
        return 0;
    for (j = 0; j < 8; j++) {
        double best = INFINITY;
        if (!(rays >> j & 1))
            continue;
        if (near_x) {
            double ux = cos(th + k->angles[j]);
            if (ux < -1e-12)
                best = x / -ux;
            else if (ux > 1e-12)
                best = (width - x) / ux;
        }
        if (near_y) {
            double uy = sin(th + k->angles[j]);
            if (uy < -1e-12)
                best = py_min(best, y / -uy);
            else if (uy > 1e-12)
                best = py_min(best, (height - y) / uy);
        }
        if (best <= limit) {
            if (!found) {
                int m;
                for (m = 0; m < 8; m++) {
                    kind[m] = 0;
                    range[m] = INFINITY;
                }
            }
            found = 1;
            kind[j] = 1;
            range[j] = py_max(best - r, 0.0);
        }
    }
    return found;
}

/* the proximity sector of a body at (ddx, ddy) from a robot heading th */
static long sector_of(Kernel *k, double ddx, double ddy, double th)
{
    double a = py_mod(py_atan2(ddy, ddx) - th, k->tau) + 0.5 * k->sector;
    return py_imod((long)py_floordiv(a, k->sector), 8);
}

/* Senses._robot_in */
static int robot_in(Kernel *k, Py_ssize_t i, double x, double y, long mask)
{
    long c = k->cell[i];
    double th = k->th[i];
    int d;
    if (!k->inner[c])
        return 0;
    for (d = 0; d < 9; d++) {
        long j;
        for (j = k->head[c + k->block[d]]; j >= 0; j = k->next[j]) {
            double ddx, ddy;
            if (j == i)
                continue;
            ddx = k->x[j] - x;
            ddy = k->y[j] - y;
            if (ddx * ddx + ddy * ddy > k->robot_reach2)
                continue;
            if (mask == k->silent_proximity)
                return 1;
            if (mask >> sector_of(k, ddx, ddy, th) & 1)
                return 1;
        }
    }
    return 0;
}

/* the landmark cell's candidates: [*start, *end) in cand_idx; -1 if outside the table */
static int lm_candidates(Kernel *k, double x, double y, long *start, long *end)
{
    long c = (long)(x / k->lm_cell) * k->lm_ny + (long)(y / k->lm_cell);
    if (c < 0 || c >= k->lm_ncells) {
        PyErr_SetString(PyExc_RuntimeError, "a robot is outside the landmark table");
        return -1;
    }
    *start = k->cand_start[c];
    *end = k->cand_start[c + 1];
    return 0;
}

/* Senses._landmarks for one candidate: 1 and the sighting when it is seen */
static int sighting(Kernel *k, long m, double x, double y, double th, double *range, double *bearing,
                    double *yaw)
{
    double lx = k->lm_x[m] - x, ly = k->lm_y[m] - y;
    double d2 = lx * lx + ly * ly, b;
    if (d2 > k->lm_range2 || lx * k->lm_nx[m] + ly * k->lm_ny_[m] >= 0.0)
        return 0;
    b = py_mod(py_atan2(ly, lx) - th + k->pi, k->tau) - k->pi;
    if (fabs(b) > k->half_fov)
        return 0;
    *range = sqrt(d2);
    *bearing = b;
    *yaw = py_mod(k->lm_yaw[m] - th + k->pi, k->tau) - k->pi;
    return 1;
}

int senses_silent(Kernel *k, Py_ssize_t i, long sensors)
{
    double x = k->x[i], y = k->y[i];
    long mask = sensors & k->silent_proximity;
    if (mask) {
        double wr = k->wall_reach;
        if (k->crowd[k->cell[i]] > 1 && robot_in(k, i, x, y, mask))
            return 0;
        if (x < wr || y < wr || x > k->width - wr || y > k->height - wr) {
            int kind[8];
            double range[8];
            if (walls(k, x, y, k->th[i], mask, kind, range))
                return 0;
        }
    }
    if (sensors & k->silent_camera) {
        long a, b, m;
        double rr, bb, yy;
        if (lm_candidates(k, x, y, &a, &b) < 0)
            return -1;
        for (m = a; m < b; m++) {
            if (sighting(k, k->cand_idx[m], x, y, k->th[i], &rr, &bb, &yy))
                return 0;
        }
    }
    if (sensors & k->silent_floor) {
        double dx = x - k->cue_x, dy = y - k->cue_y;
        double reach = k->cue_radius + k->floor_offset;
        if (dx * dx + dy * dy <= reach * reach)
            return 0;
    }
    return 1;
}

/* a plain tuple of n floats */
static PyObject *float_tuple(Py_ssize_t n, const double *v)
{
    Py_ssize_t j;
    PyObject *t = PyTuple_New(n);
    if (t == NULL)
        return NULL;
    for (j = 0; j < n; j++) {
        PyObject *f = PyFloat_FromDouble(v[j]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, j, f);
    }
    return t;
}

/* the proximity tuple: CLEAR when nothing is in range, else one reading per sensor */
static PyObject *proximity(Kernel *k, int have, const int *kind, const double *range)
{
    PyObject *prox;
    int j;
    if (!have)
        return Py_NewRef(k->CLEAR);
    prox = PyTuple_New(8);
    if (prox == NULL)
        return NULL;
    for (j = 0; j < 8; j++) {
        PyObject *r;
        if (kind[j] == 0) {
            r = Py_NewRef(k->NOTHING);
        }
        else {
            PyObject *pair[2] = {Py_NewRef(kind[j] == 1 ? k->OBSTACLE : k->ROBOT), PyFloat_FromDouble(range[j])};
            r = make_tuple(k->ProximityReading, 2, pair);
            if (r == NULL) {
                Py_DECREF(prox);
                return NULL;
            }
        }
        PyTuple_SET_ITEM(prox, j, r);
    }
    return prox;
}

/* the camera's sightings from (x, y, th): NO_LANDMARKS when none */
static PyObject *landmarks_seen(Kernel *k, double x, double y, double th)
{
    long a, b, m;
    PyObject *seen = NULL, *out;
    if (lm_candidates(k, x, y, &a, &b) < 0)
        return NULL;
    for (m = a; m < b; m++) {
        double rr, bb, yy;
        long lm = k->cand_idx[m];
        PyObject *s;
        if (!sighting(k, lm, x, y, th, &rr, &bb, &yy))
            continue;
        {
            PyObject *four[4] = {Py_NewRef(k->lm_id[lm]), PyFloat_FromDouble(rr), PyFloat_FromDouble(bb),
                                 PyFloat_FromDouble(yy)};
            s = make_tuple(k->LandmarkSighting, 4, four);
        }
        if (s == NULL || (seen == NULL && (seen = PyList_New(0)) == NULL) || PyList_Append(seen, s) < 0) {
            Py_XDECREF(s);
            Py_XDECREF(seen);
            return NULL;
        }
        Py_DECREF(s);
    }
    if (seen == NULL)
        return Py_NewRef(k->NO_LANDMARKS);
    out = PyList_AsTuple(seen);
    Py_DECREF(seen);
    return out;
}

PyObject *senses_frame(Kernel *k, Py_ssize_t i, PyObject *t)
{
    double x = k->x[i], y = k->y[i], th = k->th[i];
    double dx = x - k->cue_x, dy = y - k->cue_y;
    double reach = k->cue_radius + k->floor_offset;
    double wr = k->wall_reach;
    PyObject *items[6];
    int kind[8], have = 0, j;
    double range[8];
    /* floor IR: four sensors around the centre */
    if (dx * dx + dy * dy > reach * reach) {
        items[1] = Py_NewRef(k->DARK_FLOOR);
        items[2] = PyFloat_FromDouble(0.0);
    }
    else {
        double o = k->floor_offset, c = o * k->ux[i], s = o * k->uy[i], f[4];
        f[0] = cue_intensity(k, x + c, y + s);
        f[1] = cue_intensity(k, x - c, y - s);
        f[2] = cue_intensity(k, x - s, y + c);
        f[3] = cue_intensity(k, x + s, y - c);
        items[1] = float_tuple(4, f);
        items[2] = PyFloat_FromDouble((f[0] + f[1] + f[2] + f[3]) * 0.25);
    }
    /* proximity: walls by ray per sensor, robots by the sector they lie in */
    if (x < wr || y < wr || x > k->width - wr || y > k->height - wr)
        have = walls(k, x, y, th, k->silent_proximity, kind, range);
    if (k->crowd[k->cell[i]] > 1 && k->inner[k->cell[i]]) {
        long c = k->cell[i];
        int d;
        for (d = 0; d < 9; d++) {
            long q;
            for (q = k->head[c + k->block[d]]; q >= 0; q = k->next[q]) {
                double ddx, ddy, d2, gap;
                long sec;
                if (q == i)
                    continue;
                ddx = k->x[q] - x;
                ddy = k->y[q] - y;
                d2 = ddx * ddx + ddy * ddy;
                if (d2 > k->robot_reach2)
                    continue;
                if (!have) {
                    for (j = 0; j < 8; j++) {
                        kind[j] = 0;
                        range[j] = INFINITY;
                    }
                    have = 1;
                }
                sec = sector_of(k, ddx, ddy, th);
                gap = sqrt(d2) - 2.0 * k->radius;
                if (gap < 0.0)
                    gap = 0.0;
                if (gap < range[sec]) {
                    kind[sec] = 2;
                    range[sec] = gap;
                }
            }
        }
    }
    items[3] = proximity(k, have, kind, range);
    /* camera: landmarks in range, in the field of view, robot in front of the marker */
    items[4] = landmarks_seen(k, x, y, th);
    {
        double odo[3] = {k->ox[i], k->oy[i], k->oth[i]};
        PyObject *three[3] = {PyFloat_FromDouble(odo[0]), PyFloat_FromDouble(odo[1]), PyFloat_FromDouble(odo[2])};
        items[5] = make_tuple(k->Pose, 3, three);
    }
    items[0] = Py_NewRef(t);
    return make_tuple(k->SensorFrame, 6, items);
}
