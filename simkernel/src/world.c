/* The world's kinematics (sim_hal/world.py): grid, contact, walls, turns, the blocked and stuck
 * meters (sim_hal/stuck.py).
 *
 * Function by function the same arithmetic as World (apply, _drive, _wall_limit,
 * _contact_limit, _set_heading, _enter), BlockedMeter.blocked and Cue.  Odometry noise is
 * drawn by calling the world's own OdometryNoise (turn_error, slip), in the same order.
 */
#include <math.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_world)

/* World._enter: move robot i's grid entry to cell c, keeping the block counts */
void grid_enter(Kernel *k, Py_ssize_t i, long c)
{
    long old = k->cell[i];
    int d;
    if (old >= 0) {
        long p = k->prev[i], q = k->next[i];
        if (p >= 0)
            k->next[p] = q;
        else
            k->head[old] = q;
        if (q >= 0)
            k->prev[q] = p;
        for (d = 0; d < 9; d++)
            k->crowd[old + k->block[d]] -= 1;
    }
    k->prev[i] = -1;
    k->next[i] = k->head[c];
    if (k->head[c] >= 0)
        k->prev[k->head[c]] = (long)i;
    k->head[c] = (long)i;
    k->cell[i] = c;
    for (d = 0; d < 9; d++)
        k->crowd[c + k->block[d]] += 1;
}

/* BlockedMeter._close */
static void meter_close(Kernel *k, Py_ssize_t i)
{
    long run = k->run[i];
    if ((double)run > k->b_min_ticks) {
        k->b_ticks += run;
        k->b_episodes += 1;
        k->b_longest = py_max(k->b_longest, (double)run * k->dt);
    }
    k->run[i] = 0;
}

/* BlockedMeter.blocked: robot i was blocked in tick ``tick`` */
static void meter_blocked(Kernel *k, Py_ssize_t i, long tick)
{
    if (k->last[i] == tick - 1) {
        k->run[i] += 1;
    }
    else {
        meter_close(k, i);
        k->run[i] = 1;
    }
    k->last[i] = tick;
    k->mdirty[i] = 1;
}

/* stuck.is_wait for robot i's current command: a stop promised until after t */
static int is_wait(Kernel *k, Py_ssize_t i, double t)
{
    return k->csilent[i] == 0 && k->cuntil[i] > t && k->cv[i] == 0.0 && k->comega[i] == 0.0;
}

/* Swarm's call of StuckMeter.waited after a decision: robot i's new command, if a wait */
void stuck_waited(Kernel *k, Py_ssize_t i, double t)
{
    if (is_wait(k, i, t)) {
        k->s_waited[i] = 1;
        k->sdirty[i] = 1;
    }
}

/* StuckMeter._close */
static void stuck_close(Kernel *k, Py_ssize_t i)
{
    double length;
    if (k->s_t0[i] < 0.0)
        return;
    length = k->s_tl[i] - k->s_t0[i];
    if (length > k->s_min) {
        k->s_total += length;
        k->s_episodes += 1;
        k->s_longest = py_max(k->s_longest, length);
    }
}

/* StuckMeter.sample: the robots' positions at NAS sample time t, with the commands in force */
void stuck_sample(Kernel *k, double t)
{
    Py_ssize_t i;
    for (i = 0; i < k->n; i++) {
        double x, y;
        if (k->external[i])
            continue;
        x = k->x[i];
        y = k->y[i];
        k->sdirty[i] = 1;
        if (k->s_waited[i] || is_wait(k, i, t)) {
            k->s_waited[i] = 0;
        }
        else if (k->s_t0[i] >= 0.0) {
            double dx = x - k->s_ax[i], dy = y - k->s_ay[i];
            if (dx * dx + dy * dy <= k->s_r2) {
                k->s_tl[i] = t;
                continue;
            }
        }
        stuck_close(k, i);
        k->s_ax[i] = x;
        k->s_ay[i] = y;
        k->s_t0[i] = t;
        k->s_tl[i] = t;
    }
}

/* Cue.intensity */
double cue_intensity(Kernel *k, double px, double py)
{
    double d2 = py_pow(px - k->cue_x, 2.0) + py_pow(py - k->cue_y, 2.0);
    if (d2 > k->cue_radius2)
        return 0.0;
    return k->cue_peak * exp(k->cue_k * d2);
}

/* World.nas: robots whose centre is on the cue (Cue.contains), over N */
double world_nas(Kernel *k)
{
    long on = 0;
    Py_ssize_t i;
    for (i = 0; i < k->n; i++) {
        if (py_pow(k->x[i] - k->cue_x, 2.0) + py_pow(k->y[i] - k->cue_y, 2.0) <= k->cue_radius2)
            on++;
    }
    return (double)on / (double)k->n;
}

/* World._set_heading */
void set_heading(Kernel *k, Py_ssize_t i, double theta)
{
    theta = py_mod(theta + k->pi, 2.0 * k->pi) - k->pi;
    k->th[i] = theta;
    k->ux[i] = cos(theta);
    k->uy[i] = sin(theta);
}

/* World._wall_limit */
static double wall_limit(Kernel *k, double x, double y, double ux, double uy, double s)
{
    double r = k->radius;
    if (ux > 0.0)
        s = py_min(s, (k->width - r - x) / ux);
    else if (ux < 0.0)
        s = py_min(s, (r - x) / ux);
    if (uy > 0.0)
        s = py_min(s, (k->height - r - y) / uy);
    else if (uy < 0.0)
        s = py_min(s, (r - y) / uy);
    return s > 0.0 ? s : 0.0;
}

/* World._contact_limit */
static double contact_limit(Kernel *k, Py_ssize_t i, double x, double y, double ux, double uy, double s)
{
    double r = k->radius;
    double d2 = 4.0 * r * r;
    double reach = s + 2.0 * r;
    long c = k->cell[i];
    int d;
    if (!k->inner[c])
        return s;
    for (d = 0; d < 9; d++) {
        long j;
        for (j = k->head[c + k->block[d]]; j >= 0; j = k->next[j]) {
            double wx, wy, b, cc, disc;
            if (j == i)
                continue;
            wx = k->x[j] - x;
            wy = k->y[j] - y;
            b = wx * ux + wy * uy;
            if (b <= 0.0 || b > reach)
                continue;
            cc = wx * wx + wy * wy - d2;
            if (cc <= 0.0)
                return 0.0;
            disc = b * b - cc;
            if (disc > 0.0) {
                double t = b - sqrt(disc);
                if (t < s) {
                    if (t <= 0.0)
                        return 0.0;
                    s = t;
                }
            }
        }
    }
    return s;
}

/* a float from calling ``noise.<name>(i[, distance])``; -1 with an exception set on error */
static int noise_draw(Kernel *k, const char *name, Py_ssize_t i, double distance, int with_distance,
                      double *out)
{
    PyObject *r;
    if (with_distance)
        r = PyObject_CallMethod(k->noise, name, "nd", i, distance);
    else
        r = PyObject_CallMethod(k->noise, name, "n", i);
    if (r == NULL)
        return -1;
    *out = PyFloat_AsDouble(r);
    Py_DECREF(r);
    if (*out == -1.0 && PyErr_Occurred())
        return -1;
    return 0;
}

/* World._drive */
static int drive(Kernel *k, Py_ssize_t i, double v)
{
    double vmax = k->max_speed;
    double s = (v > vmax ? vmax : v < -vmax ? -vmax : v) * k->dt;
    double x = k->x[i], y = k->y[i], ux = k->ux[i], uy = k->uy[i];
    double r = k->radius, m, px, py;
    long c;
    if (s < 0.0) {
        ux = -ux;
        uy = -uy;
        s = -s;
    }
    m = r + s;
    if (!(m < x && x < k->width - m && m < y && y < k->height - m))
        s = wall_limit(k, x, y, ux, uy, s);
    if (s > 0.0 && k->crowd[k->cell[i]] > 1)
        s = contact_limit(k, i, x, y, ux, uy, s);
    if (s < 0.001 && v >= k->half_speed)
        meter_blocked(k, i, k->world_tick);
    if (s == 0.0)
        return 0;
    px = x + s * ux;
    py = y + s * uy;
    k->x[i] = px;
    k->y[i] = py;
    c = ((long)(px * k->per_cell) + 1) * k->ny + (long)(py * k->per_cell) + 1;
    if (c != k->cell[i]) {
        if (c <= k->ny || c >= k->ncells - k->ny) {
            PyErr_Format(PyExc_RuntimeError, "robot %zd left the arena's grid", i);
            return -1;
        }
        grid_enter(k, i, c);
    }
    if (v < 0.0)
        s = -s;
    k->ox[i] = k->ox[i] + s * k->ocos[i];
    k->oy[i] = k->oy[i] + s * k->osin[i];
    k->dirty[i] = 1;
    if (k->drift_active) {
        double e;
        if (noise_draw(k, "slip", i, s, 1, &e) < 0)
            return -1;
        set_heading(k, i, k->th[i] + e);
    }
    return 0;
}

/* World.apply: integrate robot i's command over one tick, truncated at contact */
int world_apply(Kernel *k, Py_ssize_t i, double v, double omega)
{
    if (omega == 0.0 && k->turning[i]) {
        k->turning[i] = 0;
        k->dirty[i] = 1;
    }
    if (v != 0.0 && drive(k, i, v) < 0)
        return -1;
    if (omega != 0.0) {
        double turn = omega * k->dt, limit = k->max_turn, true_turn, theta;
        if (turn > limit)
            turn = limit;
        else if (turn < -limit)
            turn = -limit;
        true_turn = turn;
        if (k->turns_active && !k->turning[i]) {
            double e;
            if (noise_draw(k, "turn_error", i, 0.0, 0, &e) < 0)
                return -1;
            true_turn += e;
        }
        k->turning[i] = 1;
        set_heading(k, i, k->th[i] + true_turn);
        theta = k->oth[i] + turn;
        k->oth[i] = theta;
        k->ocos[i] = cos(theta);
        k->osin[i] = sin(theta);
        k->dirty[i] = 1;
    }
    return 0;
}
