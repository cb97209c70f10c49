/* The Python World and Swarm are the view: commands decoded, state pulled in and pushed back.
 *
 * kernel_pull takes the World's and the Swarm's state at the start of every kernel call (so a
 * tool's World.put counts); kernel_push writes the kernel's state back before it returns.
 */
#include <math.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_sync)

/* --- commands -------------------------------------------------------------------------- */

/* Decode ``cmd`` (a MotionCommand) as robot i's current command; ``store``: into swarm.commands too */
int set_command(Kernel *k, Py_ssize_t i, PyObject *cmd, int store)
{
    double v, omega, until;
    long silent;
    if (Py_IS_TYPE(cmd, k->MotionCommand) && PyTuple_GET_SIZE(cmd) == 4) {
        v = PyFloat_AsDouble(PyTuple_GET_ITEM(cmd, 0));
        omega = PyFloat_AsDouble(PyTuple_GET_ITEM(cmd, 1));
        until = PyFloat_AsDouble(PyTuple_GET_ITEM(cmd, 2));
        silent = PyLong_AsLong(PyTuple_GET_ITEM(cmd, 3));
    }
    else {
        static const char *names[4] = {"v", "omega", "hold_until", "while_silent"};
        double f[3];
        int j;
        for (j = 0; j < 4; j++) {
            PyObject *a = PyObject_GetAttrString(cmd, names[j]);
            if (a == NULL)
                return -1;
            if (j < 3)
                f[j] = PyFloat_AsDouble(a);
            else
                silent = PyLong_AsLong(a);
            Py_DECREF(a);
        }
        v = f[0];
        omega = f[1];
        until = f[2];
    }
    if (PyErr_Occurred())
        return -1;
    k->cv[i] = v;
    k->comega[i] = omega;
    k->cuntil[i] = until;
    k->csilent[i] = silent;
    Py_INCREF(cmd);
    Py_XSETREF(k->ccmd[i], cmd);
    if (store) {
        Py_INCREF(cmd);
        if (PyList_SetItem(k->commands, i, cmd) < 0)
            return -1;
    }
    return 0;
}

/* --- pull and push: the Python World and Swarm are the view -------------------------------- */

/* ``s`` as an interned str, made once per call site (the names below are literals) */
static PyObject *interned(const char *s)
{
    static const char *keys[64];
    static PyObject *values[64];
    static int count;
    int j;
    for (j = 0; j < count; j++)
        if (keys[j] == s)
            return values[j];
    if (count == 64)
        return NULL;
    values[count] = PyUnicode_InternFromString(s);
    if (values[count] == NULL)
        return NULL;
    keys[count] = s;
    return values[count++];
}

static PyObject *getattr_s(PyObject *obj, const char *name)
{
    PyObject *key = interned(name);
    return key != NULL ? PyObject_GetAttr(obj, key) : PyObject_GetAttrString(obj, name);
}

static int setattr_s(PyObject *obj, const char *name, PyObject *v)
{
    PyObject *key = interned(name);
    return key != NULL ? PyObject_SetAttr(obj, key, v) : PyObject_SetAttrString(obj, name, v);
}

static PyObject *get_list(PyObject *obj, const char *name, Py_ssize_t n)
{
    PyObject *v = getattr_s(obj, name);
    if (v == NULL)
        return NULL;
    if (!PyList_CheckExact(v) || PyList_GET_SIZE(v) != n) {
        PyErr_Format(PyExc_TypeError, "%s must be a list of %zd items", name, n);
        Py_DECREF(v);
        return NULL;
    }
    return v;
}

static int get_double_attr(PyObject *obj, const char *name, double *out)
{
    PyObject *v = getattr_s(obj, name);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_long_attr(PyObject *obj, const char *name, long *out)
{
    PyObject *v = getattr_s(obj, name);
    if (v == NULL)
        return -1;
    *out = PyLong_AsLong(v);
    Py_DECREF(v);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

static int set_attr_double(PyObject *obj, const char *name, double value)
{
    PyObject *v = PyFloat_FromDouble(value);
    int rc;
    if (v == NULL)
        return -1;
    rc = setattr_s(obj, name, v);
    Py_DECREF(v);
    return rc;
}

static int set_attr_long(PyObject *obj, const char *name, long value)
{
    PyObject *v = PyLong_FromLong(value);
    int rc;
    if (v == NULL)
        return -1;
    rc = setattr_s(obj, name, v);
    Py_DECREF(v);
    return rc;
}

enum {
    L_XS, L_YS, L_THS, L_UX, L_UY, L_COS, L_SIN, L_TURN, L_CELL, L_ODO, /* the World's */
    L_RUN, L_LAST,                                                       /* the BlockedMeter's */
    L_SAX, L_SAY, L_ST0, L_STL, L_SWAIT,                                 /* the StuckMeter's */
    NLISTS
};
static const char *LIST_NAMES[NLISTS] = {"xs",       "ys",       "ths",     "ux",       "uy",    "_odo_cos",
                                         "_odo_sin", "_turning", "cell_of", "odometry", "_run",  "_last",
                                         "_ax",      "_ay",      "_t0",     "_tl",      "_waited"};

static int fetch_lists(Kernel *k, PyObject **lists)
{
    int j;
    for (j = 0; j < NLISTS; j++) {
        PyObject *owner = j >= L_SAX ? k->stuck : j >= L_RUN ? k->meter : k->world;
        lists[j] = get_list(owner, LIST_NAMES[j], k->n);
        if (lists[j] == NULL) {
            while (j > 0)
                Py_DECREF(lists[--j]);
            return -1;
        }
    }
    return 0;
}

static void drop_lists(PyObject **lists)
{
    int j;
    for (j = 0; j < NLISTS; j++)
        Py_DECREF(lists[j]);
}

static int as_double(PyObject *o, double *out)
{
    *out = PyFloat_AsDouble(o);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* Take the World's and the Swarm's state (someone may have changed it since the last push) */
int kernel_pull(Kernel *k)
{
    PyObject *lists[NLISTS], *cue;
    Py_ssize_t i;
    long flag;
    if (fetch_lists(k, lists) < 0)
        return -1;
    for (i = 0; i < k->n; i++) {
        PyObject *odo = PyList_GET_ITEM(lists[L_ODO], i);
        long c, turning;
        if (as_double(PyList_GET_ITEM(lists[L_XS], i), &k->x[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_YS], i), &k->y[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_THS], i), &k->th[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_UX], i), &k->ux[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_UY], i), &k->uy[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_COS], i), &k->ocos[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_SIN], i), &k->osin[i]) < 0)
            goto fail;
        if (!PyTuple_Check(odo) || PyTuple_GET_SIZE(odo) != 3) {
            PyErr_SetString(PyExc_TypeError, "odometry must hold Pose tuples");
            goto fail;
        }
        if (as_double(PyTuple_GET_ITEM(odo, 0), &k->ox[i]) < 0 ||
            as_double(PyTuple_GET_ITEM(odo, 1), &k->oy[i]) < 0 ||
            as_double(PyTuple_GET_ITEM(odo, 2), &k->oth[i]) < 0)
            goto fail;
        turning = PyObject_IsTrue(PyList_GET_ITEM(lists[L_TURN], i));
        if (turning < 0)
            goto fail;
        k->turning[i] = (char)turning;
        c = PyLong_AsLong(PyList_GET_ITEM(lists[L_CELL], i));
        if (c == -1 && PyErr_Occurred())
            goto fail;
        if (c != k->cell[i]) {
            if (c - k->ny - 1 < 0 || c + k->ny + 1 >= k->ncells) {
                PyErr_Format(PyExc_ValueError, "robot %zd is outside the grid", i);
                goto fail;
            }
            grid_enter(k, i, c);
        }
        k->run[i] = PyLong_AsLong(PyList_GET_ITEM(lists[L_RUN], i));
        k->last[i] = PyLong_AsLong(PyList_GET_ITEM(lists[L_LAST], i));
        if (PyErr_Occurred())
            goto fail;
        if (as_double(PyList_GET_ITEM(lists[L_SAX], i), &k->s_ax[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_SAY], i), &k->s_ay[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_ST0], i), &k->s_t0[i]) < 0 ||
            as_double(PyList_GET_ITEM(lists[L_STL], i), &k->s_tl[i]) < 0)
            goto fail;
        flag = PyObject_IsTrue(PyList_GET_ITEM(lists[L_SWAIT], i));
        if (flag < 0)
            goto fail;
        k->s_waited[i] = (char)flag;
        k->dirty[i] = 0;
        k->mdirty[i] = 0;
        k->sdirty[i] = 0;
    }
    drop_lists(lists);
    if (get_long_attr(k->world, "tick", &k->world_tick) < 0 || get_long_attr(k->meter, "ticks", &k->b_ticks) < 0 ||
        get_long_attr(k->meter, "episodes", &k->b_episodes) < 0 ||
        get_double_attr(k->meter, "longest_s", &k->b_longest) < 0 ||
        get_double_attr(k->stuck, "total_s", &k->s_total) < 0 ||
        get_long_attr(k->stuck, "episodes", &k->s_episodes) < 0 ||
        get_double_attr(k->stuck, "longest_s", &k->s_longest) < 0)
        return -1;
    cue = getattr_s(k->world, "cue");
    if (cue == NULL)
        return -1;
    if (get_double_attr(cue, "x", &k->cue_x) < 0 || get_double_attr(cue, "y", &k->cue_y) < 0) {
        Py_DECREF(cue);
        return -1;
    }
    Py_DECREF(cue);
    /* the swarm */
    if (get_long_attr(k->swarm, "ticks", &k->ticks) < 0 || get_long_attr(k->swarm, "cue_moved", &flag) < 0 ||
        get_double_attr(k->swarm, "_next_sample", &k->next_sample) < 0)
        return -1;
    k->cue_moved = flag != 0;
    Py_XSETREF(k->controllers, get_list(k->swarm, "controllers", k->n));
    Py_XSETREF(k->rngs, get_list(k->swarm, "rngs", k->n));
    Py_XSETREF(k->commands, get_list(k->swarm, "commands", k->n));
    Py_XSETREF(k->samples, getattr_s(k->swarm, "samples"));
    if (k->controllers == NULL || k->rngs == NULL || k->commands == NULL || k->samples == NULL)
        return -1;
    if (!PyList_Check(k->samples)) {
        PyErr_SetString(PyExc_TypeError, "swarm.samples must be a list");
        return -1;
    }
    for (i = 0; i < k->n; i++) {
        PyObject *cmd = PyList_GET_ITEM(k->commands, i);
        if (cmd != k->ccmd[i] && set_command(k, i, cmd, 0) < 0)
            return -1;
    }
    return 0;
fail:
    drop_lists(lists);
    return -1;
}

static int list_set_double(PyObject *list, Py_ssize_t i, double v)
{
    PyObject *f = PyFloat_FromDouble(v);
    if (f == NULL)
        return -1;
    return PyList_SetItem(list, i, f);
}

static int list_set_long(PyObject *list, Py_ssize_t i, long v)
{
    PyObject *f = PyLong_FromLong(v);
    if (f == NULL)
        return -1;
    return PyList_SetItem(list, i, f);
}

/* Hand the kernel's state back to the World and the Swarm */
int kernel_push(Kernel *k)
{
    PyObject *lists[NLISTS], *cue;
    Py_ssize_t i;
    int rc = -1;
    if (fetch_lists(k, lists) < 0)
        return -1;
    for (i = 0; i < k->n; i++) {
        long c;
        if (k->dirty[i]) {
            PyObject *three[3] = {PyFloat_FromDouble(k->ox[i]), PyFloat_FromDouble(k->oy[i]),
                                  PyFloat_FromDouble(k->oth[i])};
            PyObject *pose = make_tuple(k->Pose, 3, three);
            if (pose == NULL || PyList_SetItem(lists[L_ODO], i, pose) < 0)
                goto done;
            if (list_set_double(lists[L_XS], i, k->x[i]) < 0 || list_set_double(lists[L_YS], i, k->y[i]) < 0 ||
                list_set_double(lists[L_THS], i, k->th[i]) < 0 || list_set_double(lists[L_UX], i, k->ux[i]) < 0 ||
                list_set_double(lists[L_UY], i, k->uy[i]) < 0 ||
                list_set_double(lists[L_COS], i, k->ocos[i]) < 0 ||
                list_set_double(lists[L_SIN], i, k->osin[i]) < 0 ||
                PyList_SetItem(lists[L_TURN], i, PyBool_FromLong(k->turning[i])) < 0)
                goto done;
            k->dirty[i] = 0;
        }
        if (k->mdirty[i]) {
            if (list_set_long(lists[L_RUN], i, k->run[i]) < 0 || list_set_long(lists[L_LAST], i, k->last[i]) < 0)
                goto done;
            k->mdirty[i] = 0;
        }
        if (k->sdirty[i]) {
            if (list_set_double(lists[L_SAX], i, k->s_ax[i]) < 0 || list_set_double(lists[L_SAY], i, k->s_ay[i]) < 0 ||
                list_set_double(lists[L_ST0], i, k->s_t0[i]) < 0 || list_set_double(lists[L_STL], i, k->s_tl[i]) < 0 ||
                PyList_SetItem(lists[L_SWAIT], i, PyBool_FromLong(k->s_waited[i])) < 0)
                goto done;
            k->sdirty[i] = 0;
        }
        c = PyLong_AsLong(PyList_GET_ITEM(lists[L_CELL], i));
        if (c == -1 && PyErr_Occurred())
            goto done;
        if (c != k->cell[i]) {
            /* World._enter keeps the Python grid's lists and block counts */
            PyObject *r;
            r = PyObject_CallMethod(k->world, "_enter", "nl", i, k->cell[i]);
            if (r == NULL)
                goto done;
            Py_DECREF(r);
        }
    }
    rc = 0;
done:
    drop_lists(lists);
    if (rc < 0)
        return -1;
    if (set_attr_long(k->world, "tick", k->world_tick) < 0 || set_attr_long(k->meter, "ticks", k->b_ticks) < 0 ||
        set_attr_long(k->meter, "episodes", k->b_episodes) < 0 ||
        set_attr_double(k->meter, "longest_s", k->b_longest) < 0 ||
        set_attr_double(k->stuck, "total_s", k->s_total) < 0 ||
        set_attr_long(k->stuck, "episodes", k->s_episodes) < 0 ||
        set_attr_double(k->stuck, "longest_s", k->s_longest) < 0)
        return -1;
    cue = getattr_s(k->world, "cue");
    if (cue == NULL)
        return -1;
    if (set_attr_double(cue, "x", k->cue_x) < 0 || set_attr_double(cue, "y", k->cue_y) < 0) {
        Py_DECREF(cue);
        return -1;
    }
    Py_DECREF(cue);
    if (set_attr_long(k->swarm, "ticks", k->ticks) < 0 ||
        setattr_s(k->swarm, "cue_moved", k->cue_moved ? Py_True : Py_False) < 0 ||
        set_attr_double(k->swarm, "_next_sample", k->next_sample) < 0)
        return -1;
    return 0;
}
