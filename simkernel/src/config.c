/* The kernel's configuration (from sim_hal/kernel.py's dict) and its life cycle as a GC object. */
#include <math.h>
#include <string.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_config)

/* --- configuration helpers ------------------------------------------------------------- */

static PyObject *cfg_item(PyObject *cfg, const char *key)
{
    PyObject *v = PyDict_GetItemString(cfg, key); /* borrowed */
    if (v == NULL)
        PyErr_Format(PyExc_KeyError, "kernel configuration: missing %s", key);
    return v;
}

static int cfg_double(PyObject *cfg, const char *key, double *out)
{
    PyObject *v = cfg_item(cfg, key);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int cfg_long(PyObject *cfg, const char *key, long *out)
{
    PyObject *v = cfg_item(cfg, key);
    if (v == NULL)
        return -1;
    *out = PyLong_AsLong(v);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

static int cfg_object(PyObject *cfg, const char *key, PyObject **out)
{
    PyObject *v = cfg_item(cfg, key);
    if (v == NULL)
        return -1;
    *out = Py_NewRef(v);
    return 0;
}

static int cfg_type(PyObject *cfg, const char *key, PyTypeObject **out)
{
    PyObject *v = cfg_item(cfg, key);
    if (v == NULL)
        return -1;
    if (!PyType_Check(v) || !PyType_IsSubtype((PyTypeObject *)v, &PyTuple_Type)) {
        PyErr_Format(PyExc_TypeError, "kernel configuration: %s must be a tuple type", key);
        return -1;
    }
    *out = (PyTypeObject *)Py_NewRef(v);
    return 0;
}

/* a sequence of doubles into a fresh array of ``n`` */
static int cfg_doubles(PyObject *cfg, const char *key, Py_ssize_t n, double *out)
{
    PyObject *v = cfg_item(cfg, key), *seq;
    Py_ssize_t j;
    if (v == NULL)
        return -1;
    seq = PySequence_Fast(v, key);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "kernel configuration: %s must have %zd items", key, n);
        return -1;
    }
    for (j = 0; j < n; j++) {
        out[j] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, j));
        if (out[j] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

#define ALLOC(ptr, count)                                                                          \
    do {                                                                                           \
        (ptr) = PyMem_Calloc((size_t)((count) > 0 ? (count) : 1), sizeof(*(ptr)));                \
        if ((ptr) == NULL) {                                                                       \
            PyErr_NoMemory();                                                                      \
            return -1;                                                                             \
        }                                                                                          \
    } while (0)

/* --- the type -------------------------------------------------------------------------- */

static int alloc_arrays(Kernel *k)
{
    Py_ssize_t n = k->n;
    ALLOC(k->x, n);
    ALLOC(k->y, n);
    ALLOC(k->th, n);
    ALLOC(k->ux, n);
    ALLOC(k->uy, n);
    ALLOC(k->ox, n);
    ALLOC(k->oy, n);
    ALLOC(k->oth, n);
    ALLOC(k->ocos, n);
    ALLOC(k->osin, n);
    ALLOC(k->turning, n);
    ALLOC(k->cell, n);
    ALLOC(k->next, n);
    ALLOC(k->prev, n);
    ALLOC(k->run, n);
    ALLOC(k->last, n);
    ALLOC(k->external, n);
    ALLOC(k->cv, n);
    ALLOC(k->comega, n);
    ALLOC(k->cuntil, n);
    ALLOC(k->csilent, n);
    ALLOC(k->ccmd, n);
    ALLOC(k->dirty, n);
    ALLOC(k->mdirty, n);
    ALLOC(k->s_ax, n);
    ALLOC(k->s_ay, n);
    ALLOC(k->s_t0, n);
    ALLOC(k->s_tl, n);
    ALLOC(k->s_waited, n);
    ALLOC(k->sdirty, n);
    ALLOC(k->head, k->ncells);
    ALLOC(k->crowd, k->ncells);
    ALLOC(k->inner, k->ncells);
    return 0;
}

static int init_landmarks(Kernel *k, PyObject *cfg)
{
    PyObject *lms = cfg_item(cfg, "landmarks"), *cells;
    Py_ssize_t j, total = 0;
    if (lms == NULL)
        return -1;
    if (!PyList_Check(lms)) {
        PyErr_SetString(PyExc_TypeError, "kernel configuration: landmarks must be a list");
        return -1;
    }
    k->nlm = PyList_GET_SIZE(lms);
    ALLOC(k->lm_x, k->nlm);
    ALLOC(k->lm_y, k->nlm);
    ALLOC(k->lm_nx, k->nlm);
    ALLOC(k->lm_ny_, k->nlm);
    ALLOC(k->lm_yaw, k->nlm);
    ALLOC(k->lm_id, k->nlm);
    for (j = 0; j < k->nlm; j++) {
        PyObject *id;
        if (!PyArg_ParseTuple(PyList_GET_ITEM(lms, j), "Odddd", &id, &k->lm_x[j], &k->lm_y[j], &k->lm_nx[j],
                              &k->lm_ny_[j]))
            return -1;
        k->lm_id[j] = Py_NewRef(id);
        k->lm_yaw[j] = py_atan2(k->lm_ny_[j], k->lm_nx[j]);
    }
    cells = cfg_item(cfg, "lm_cells");
    if (cells == NULL)
        return -1;
    if (!PyList_Check(cells)) {
        PyErr_SetString(PyExc_TypeError, "kernel configuration: lm_cells must be a list");
        return -1;
    }
    k->lm_ncells = PyList_GET_SIZE(cells);
    for (j = 0; j < k->lm_ncells; j++) {
        PyObject *c = PyList_GET_ITEM(cells, j);
        if (!PyList_Check(c)) {
            PyErr_SetString(PyExc_TypeError, "kernel configuration: lm_cells must hold lists");
            return -1;
        }
        total += PyList_GET_SIZE(c);
    }
    ALLOC(k->cand_start, k->lm_ncells + 1);
    ALLOC(k->cand_idx, total);
    total = 0;
    for (j = 0; j < k->lm_ncells; j++) {
        PyObject *c = PyList_GET_ITEM(cells, j);
        Py_ssize_t m;
        k->cand_start[j] = (long)total;
        for (m = 0; m < PyList_GET_SIZE(c); m++) {
            long idx = PyLong_AsLong(PyList_GET_ITEM(c, m));
            if (idx == -1 && PyErr_Occurred())
                return -1;
            if (idx < 0 || idx >= k->nlm) {
                PyErr_SetString(PyExc_ValueError, "kernel configuration: bad landmark index");
                return -1;
            }
            k->cand_idx[total++] = idx;
        }
    }
    k->cand_start[k->lm_ncells] = (long)total;
    return 0;
}

int Kernel_init(Kernel *k, PyObject *args, PyObject *kwds)
{
    PyObject *cfg, *v;
    long n, flag;
    Py_ssize_t j;
    if (!PyArg_ParseTuple(args, "O!", &PyDict_Type, &cfg))
        return -1;
    if (k->world != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "a kernel is initialised once");
        return -1;
    }
    if (cfg_long(cfg, "n", &n) < 0 || cfg_long(cfg, "ny", &k->ny) < 0 || cfg_long(cfg, "ncells", &k->ncells) < 0)
        return -1;
    if (n < 1 || k->ny < 3 || k->ncells < 3 * k->ny) {
        PyErr_SetString(PyExc_ValueError, "kernel configuration: bad sizes");
        return -1;
    }
    k->n = n;
    if (alloc_arrays(k) < 0)
        return -1;
    if (cfg_double(cfg, "width", &k->width) < 0 || cfg_double(cfg, "height", &k->height) < 0 ||
        cfg_double(cfg, "dt", &k->dt) < 0 || cfg_double(cfg, "radius", &k->radius) < 0 ||
        cfg_double(cfg, "max_speed", &k->max_speed) < 0 || cfg_double(cfg, "max_turn", &k->max_turn) < 0 ||
        cfg_double(cfg, "half_speed", &k->half_speed) < 0 || cfg_double(cfg, "per_cell", &k->per_cell) < 0 ||
        cfg_double(cfg, "cue_radius", &k->cue_radius) < 0 || cfg_double(cfg, "cue_radius2", &k->cue_radius2) < 0 ||
        cfg_double(cfg, "cue_peak", &k->cue_peak) < 0 || cfg_double(cfg, "cue_k", &k->cue_k) < 0 ||
        cfg_double(cfg, "min_ticks", &k->b_min_ticks) < 0 || cfg_double(cfg, "stuck_r2", &k->s_r2) < 0 ||
        cfg_double(cfg, "stuck_min_s", &k->s_min) < 0 || cfg_double(cfg, "r_col", &k->r_col) < 0 ||
        cfg_double(cfg, "robot_reach2", &k->robot_reach2) < 0 || cfg_double(cfg, "wall_reach", &k->wall_reach) < 0 ||
        cfg_double(cfg, "floor_offset", &k->floor_offset) < 0 || cfg_double(cfg, "half_fov", &k->half_fov) < 0 ||
        cfg_double(cfg, "lm_range2", &k->lm_range2) < 0 || cfg_double(cfg, "lm_cell", &k->lm_cell) < 0 ||
        cfg_long(cfg, "lm_ny", &k->lm_ny) < 0 || cfg_double(cfg, "sector", &k->sector) < 0 ||
        cfg_double(cfg, "tau", &k->tau) < 0 || cfg_double(cfg, "pi", &k->pi) < 0 ||
        cfg_double(cfg, "half_pi", &k->half_pi) < 0 || cfg_doubles(cfg, "angles", 8, k->angles) < 0 ||
        cfg_double(cfg, "interval", &k->interval) < 0 ||
        cfg_long(cfg, "silent_proximity", &k->silent_proximity) < 0 ||
        cfg_long(cfg, "silent_camera", &k->silent_camera) < 0 || cfg_long(cfg, "silent_floor", &k->silent_floor) < 0)
        return -1;
    {
        double block[9];
        if (cfg_doubles(cfg, "block", 9, block) < 0)
            return -1;
        for (j = 0; j < 9; j++)
            k->block[j] = (long)block[j];
    }
    if (cfg_long(cfg, "turns_active", &flag) < 0)
        return -1;
    k->turns_active = flag != 0;
    if (cfg_long(cfg, "drift_active", &flag) < 0)
        return -1;
    k->drift_active = flag != 0;
    if (cfg_long(cfg, "exact", &flag) < 0)
        return -1;
    k->exact = flag != 0;
    /* the grid's border ring: Python's blocks[c] is [] there */
    v = cfg_item(cfg, "inner");
    if (v == NULL)
        return -1;
    if (!PyList_Check(v) || PyList_GET_SIZE(v) != k->ncells) {
        PyErr_SetString(PyExc_ValueError, "kernel configuration: inner must be a list of ncells");
        return -1;
    }
    for (j = 0; j < k->ncells; j++) {
        k->inner[j] = (char)PyObject_IsTrue(PyList_GET_ITEM(v, j));
        k->head[j] = -1;
    }
    for (j = 0; j < k->n; j++) {
        k->cell[j] = -1;
        k->next[j] = k->prev[j] = -1;
    }
    /* the cue's move */
    v = cfg_item(cfg, "change_time");
    if (v == NULL)
        return -1;
    k->has_change = v != Py_None;
    if (k->has_change) {
        if (cfg_double(cfg, "change_time", &k->change_time) < 0)
            return -1;
        if (!PyArg_ParseTuple(cfg_item(cfg, "move_to"), "dd", &k->move_x, &k->move_y))
            return -1;
    }
    if (cfg_object(cfg, "external", &k->ext_list) < 0)
        return -1;
    if (!PyList_Check(k->ext_list)) {
        PyErr_SetString(PyExc_TypeError, "kernel configuration: external must be a list");
        return -1;
    }
    for (j = 0; j < PyList_GET_SIZE(k->ext_list); j++) {
        Py_ssize_t i = PyLong_AsSsize_t(PyList_GET_ITEM(k->ext_list, j));
        if (i < 0 || i >= k->n) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "kernel configuration: bad external robot");
            return -1;
        }
        k->external[i] = 1;
    }
    if (init_landmarks(k, cfg) < 0)
        return -1;
    if (cfg_type(cfg, "SensorFrame", &k->SensorFrame) < 0 || cfg_type(cfg, "Pose", &k->Pose) < 0 ||
        cfg_type(cfg, "ProximityReading", &k->ProximityReading) < 0 ||
        cfg_type(cfg, "LandmarkSighting", &k->LandmarkSighting) < 0 ||
        cfg_type(cfg, "MotionCommand", &k->MotionCommand) < 0 || cfg_object(cfg, "CLEAR", &k->CLEAR) < 0 ||
        cfg_object(cfg, "NOTHING", &k->NOTHING) < 0 || cfg_object(cfg, "DARK_FLOOR", &k->DARK_FLOOR) < 0 ||
        cfg_object(cfg, "NO_LANDMARKS", &k->NO_LANDMARKS) < 0 || cfg_object(cfg, "OBSTACLE", &k->OBSTACLE) < 0 ||
        cfg_object(cfg, "ROBOT", &k->ROBOT) < 0 || cfg_object(cfg, "STOP", &k->STOP) < 0 ||
        cfg_object(cfg, "noise", &k->noise) < 0 || cfg_object(cfg, "meter", &k->meter) < 0 ||
        cfg_object(cfg, "stuck", &k->stuck) < 0 || cfg_object(cfg, "swarm", &k->swarm) < 0)
        return -1;
    /* last: a kernel with a world is a usable kernel */
    return cfg_object(cfg, "world", &k->world);
}

int Kernel_traverse(Kernel *k, visitproc visit, void *arg)
{
    Py_ssize_t j;
    Py_VISIT(k->world);
    Py_VISIT(k->meter);
    Py_VISIT(k->stuck);
    Py_VISIT(k->swarm);
    Py_VISIT(k->noise);
    Py_VISIT(k->controllers);
    Py_VISIT(k->rngs);
    Py_VISIT(k->commands);
    Py_VISIT(k->samples);
    Py_VISIT(k->ext_list);
    Py_VISIT(k->SensorFrame);
    Py_VISIT(k->Pose);
    Py_VISIT(k->ProximityReading);
    Py_VISIT(k->LandmarkSighting);
    Py_VISIT(k->MotionCommand);
    Py_VISIT(k->CLEAR);
    Py_VISIT(k->NOTHING);
    Py_VISIT(k->DARK_FLOOR);
    Py_VISIT(k->NO_LANDMARKS);
    Py_VISIT(k->OBSTACLE);
    Py_VISIT(k->ROBOT);
    Py_VISIT(k->STOP);
    if (k->ccmd != NULL)
        for (j = 0; j < k->n; j++)
            Py_VISIT(k->ccmd[j]);
    if (k->lm_id != NULL)
        for (j = 0; j < k->nlm; j++)
            Py_VISIT(k->lm_id[j]);
    return 0;
}

int Kernel_clear(Kernel *k)
{
    Py_ssize_t j;
    Py_CLEAR(k->world);
    Py_CLEAR(k->meter);
    Py_CLEAR(k->stuck);
    Py_CLEAR(k->swarm);
    Py_CLEAR(k->noise);
    Py_CLEAR(k->controllers);
    Py_CLEAR(k->rngs);
    Py_CLEAR(k->commands);
    Py_CLEAR(k->samples);
    Py_CLEAR(k->ext_list);
    Py_CLEAR(k->SensorFrame);
    Py_CLEAR(k->Pose);
    Py_CLEAR(k->ProximityReading);
    Py_CLEAR(k->LandmarkSighting);
    Py_CLEAR(k->MotionCommand);
    Py_CLEAR(k->CLEAR);
    Py_CLEAR(k->NOTHING);
    Py_CLEAR(k->DARK_FLOOR);
    Py_CLEAR(k->NO_LANDMARKS);
    Py_CLEAR(k->OBSTACLE);
    Py_CLEAR(k->ROBOT);
    Py_CLEAR(k->STOP);
    if (k->ccmd != NULL)
        for (j = 0; j < k->n; j++)
            Py_CLEAR(k->ccmd[j]);
    if (k->lm_id != NULL)
        for (j = 0; j < k->nlm; j++)
            Py_CLEAR(k->lm_id[j]);
    return 0;
}

void Kernel_dealloc(Kernel *k)
{
    PyObject_GC_UnTrack(k);
    Kernel_clear(k);
    PyMem_Free(k->x);
    PyMem_Free(k->y);
    PyMem_Free(k->th);
    PyMem_Free(k->ux);
    PyMem_Free(k->uy);
    PyMem_Free(k->ox);
    PyMem_Free(k->oy);
    PyMem_Free(k->oth);
    PyMem_Free(k->ocos);
    PyMem_Free(k->osin);
    PyMem_Free(k->turning);
    PyMem_Free(k->cell);
    PyMem_Free(k->next);
    PyMem_Free(k->prev);
    PyMem_Free(k->run);
    PyMem_Free(k->last);
    PyMem_Free(k->external);
    PyMem_Free(k->cv);
    PyMem_Free(k->comega);
    PyMem_Free(k->cuntil);
    PyMem_Free(k->csilent);
    PyMem_Free(k->ccmd);
    PyMem_Free(k->dirty);
    PyMem_Free(k->mdirty);
    PyMem_Free(k->s_ax);
    PyMem_Free(k->s_ay);
    PyMem_Free(k->s_t0);
    PyMem_Free(k->s_tl);
    PyMem_Free(k->s_waited);
    PyMem_Free(k->sdirty);
    PyMem_Free(k->head);
    PyMem_Free(k->crowd);
    PyMem_Free(k->inner);
    PyMem_Free(k->lm_x);
    PyMem_Free(k->lm_y);
    PyMem_Free(k->lm_nx);
    PyMem_Free(k->lm_ny_);
    PyMem_Free(k->lm_yaw);
    PyMem_Free(k->lm_id);
    PyMem_Free(k->cand_start);
    PyMem_Free(k->cand_idx);
    Py_TYPE(k)->tp_free((PyObject *)k);
}
