/* kobot_simkernel: the optional compiled kernel of kobot-agent's simulator.
 *
 * A Kernel owns a copy of one Swarm's world state in C arrays and steps it exactly as
 * Swarm.step's fast path does (or, with ``exact``, its plain stepping), calling back into
 * Python only where the Python simulator runs Python the kernel cannot replace: a
 * controller's step (the very same pure-Python controller), and the world's noise draws.
 * The Python World stays the view other tools read: every call pulls the World's state in
 * first (so World.put and friends are honoured) and pushes the kernel's state back at the
 * end.  sim_hal/kernel.py builds the configuration dict and documents the protocol.
 */
#include <math.h>
#include <string.h>

#include "kernel.h"

DEFINE_CONTRACTION_CHECK(rounds_module)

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

/* --- commands -------------------------------------------------------------------------- */

/* Decode ``cmd`` (a MotionCommand) as robot i's current command; ``store``: into swarm.commands too */
static int set_command(Kernel *k, Py_ssize_t i, PyObject *cmd, int store)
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

enum { L_XS, L_YS, L_THS, L_UX, L_UY, L_COS, L_SIN, L_TURN, L_CELL, L_ODO, L_RUN, L_LAST, NLISTS };
static const char *LIST_NAMES[NLISTS] = {"xs",    "ys",       "ths",     "ux",      "uy",   "_odo_cos",
                                         "_odo_sin", "_turning", "cell_of", "odometry", "_run", "_last"};

static int fetch_lists(Kernel *k, PyObject **lists)
{
    int j;
    for (j = 0; j < NLISTS; j++) {
        PyObject *owner = j >= L_RUN ? k->meter : k->world;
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
static int pull(Kernel *k)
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
        k->dirty[i] = 0;
        k->mdirty[i] = 0;
    }
    drop_lists(lists);
    if (get_long_attr(k->world, "tick", &k->world_tick) < 0 || get_long_attr(k->meter, "ticks", &k->b_ticks) < 0 ||
        get_long_attr(k->meter, "episodes", &k->b_episodes) < 0 ||
        get_double_attr(k->meter, "longest_s", &k->b_longest) < 0)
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
static int push(Kernel *k)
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
        set_attr_double(k->meter, "longest_s", k->b_longest) < 0)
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

/* --- stepping -------------------------------------------------------------------------- */

static PyObject *STEP_NAME; /* "step", interned */

/* Sense robot i and step its controller: its command for the tick starting at t */
static int decide(Kernel *k, Py_ssize_t i, double t, PyObject **tobj)
{
    PyObject *frame, *cmd, *args[4];
    int rc;
    if (*tobj == NULL && (*tobj = PyFloat_FromDouble(t)) == NULL)
        return -1;
    frame = senses_frame(k, i, *tobj);
    if (frame == NULL)
        return -1;
    args[0] = Py_NewRef(PyList_GET_ITEM(k->controllers, i));
    args[1] = frame;
    args[2] = *tobj;
    args[3] = Py_NewRef(PyList_GET_ITEM(k->rngs, i));
    cmd = PyObject_VectorcallMethod(STEP_NAME, args, 4 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    Py_DECREF(args[0]);
    Py_DECREF(args[3]);
    Py_DECREF(frame);
    if (cmd == NULL)
        return -1;
    rc = set_command(k, i, cmd, 1);
    Py_DECREF(cmd);
    return rc;
}

/* Swarm.step for one tick: cue, NAS sample, external commands, decisions, integration */
static int tick(Kernel *k, PyObject *external)
{
    double t = (double)k->ticks * k->dt;
    PyObject *tobj = NULL;
    Py_ssize_t i;
    int rc = -1;
    if (k->has_change && !k->cue_moved && t >= k->change_time) {
        k->cue_x = k->move_x;
        k->cue_y = k->move_y;
        k->cue_moved = 1;
    }
    if (t >= k->next_sample) {
        PyObject *sample = Py_BuildValue("(dd)", t, world_nas(k));
        if (sample == NULL)
            return -1;
        rc = PyList_Append(k->samples, sample);
        Py_DECREF(sample);
        if (rc < 0)
            return -1;
        rc = -1;
        k->next_sample += k->interval;
    }
    if (PyList_GET_SIZE(k->ext_list) > 0) {
        int given = external != NULL && external != Py_None ? PyObject_IsTrue(external) : 0;
        if (given < 0)
            return -1;
        for (i = 0; i < PyList_GET_SIZE(k->ext_list); i++) {
            PyObject *key = PyList_GET_ITEM(k->ext_list, i), *cmd;
            Py_ssize_t robot = PyLong_AsSsize_t(key);
            int bad;
            if (given)
                cmd = PyObject_CallMethod(external, "get", "OO", key, k->STOP);
            else
                cmd = Py_NewRef(k->STOP);
            if (cmd == NULL)
                return -1;
            bad = set_command(k, robot, cmd, 1);
            Py_DECREF(cmd);
            if (bad < 0)
                return -1;
        }
    }
    for (i = 0; i < k->n; i++) {
        if (k->external[i])
            continue;
        if (!k->exact) {
            /* a promise holds until hold_until (0: no end) and, with while_silent, while silent */
            long sensors = k->csilent[i];
            double until = k->cuntil[i];
            if (sensors) {
                if (until == 0.0 || t < until) {
                    int s = senses_silent(k, i, sensors);
                    if (s < 0)
                        goto done;
                    if (s)
                        continue;
                }
            }
            else if (t < until) {
                continue;
            }
        }
        if (decide(k, i, t, &tobj) < 0)
            goto done;
    }
    k->world_tick = k->ticks;
    for (i = 0; i < k->n; i++) {
        if ((k->cv[i] != 0.0 || k->comega[i] != 0.0) && world_apply(k, i, k->cv[i], k->comega[i]) < 0)
            goto done;
    }
    k->ticks += 1;
    rc = 0;
done:
    Py_XDECREF(tobj);
    return rc;
}

static int enter(Kernel *k)
{
    if (k->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the kernel is already stepping (re-entered from a callback)");
        return -1;
    }
    if (k->world == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "the kernel is not initialised");
        return -1;
    }
    k->busy = 1;
    if (pull(k) < 0) {
        k->busy = 0;
        return -1;
    }
    return 0;
}

/* push, keeping a pending exception (ok < 0) the one the caller sees */
static PyObject *leave(Kernel *k, int ok, PyObject *result)
{
    PyObject *type, *value, *tb;
    k->busy = 0;
    if (ok < 0) {
        Py_XDECREF(result);
        PyErr_Fetch(&type, &value, &tb);
        if (push(k) < 0)
            PyErr_Clear();
        PyErr_Restore(type, value, tb);
        return NULL;
    }
    if (push(k) < 0) {
        Py_XDECREF(result);
        return NULL;
    }
    return result;
}

static PyObject *Kernel_run(Kernel *k, PyObject *arg)
{
    long end = PyLong_AsLong(arg);
    int ok = 0;
    if (end == -1 && PyErr_Occurred())
        return NULL;
    if (enter(k) < 0)
        return NULL;
    while (k->ticks < end) {
        if (tick(k, NULL) < 0) {
            ok = -1;
            break;
        }
    }
    return leave(k, ok, Py_NewRef(Py_None));
}

static PyObject *Kernel_step(Kernel *k, PyObject *external)
{
    int ok;
    if (enter(k) < 0)
        return NULL;
    ok = tick(k, external);
    return leave(k, ok, Py_NewRef(Py_None));
}

static int robot_arg(Kernel *k, PyObject *arg, Py_ssize_t *i)
{
    *i = PyLong_AsSsize_t(arg);
    if (*i == -1 && PyErr_Occurred())
        return -1;
    if (*i < 0 || *i >= k->n) {
        PyErr_Format(PyExc_IndexError, "no robot %zd", *i);
        return -1;
    }
    return 0;
}

/* the test hooks: one World or Senses operation, through the kernel */
static PyObject *Kernel_frame(Kernel *k, PyObject *args)
{
    PyObject *robot, *t, *frame;
    Py_ssize_t i;
    if (!PyArg_ParseTuple(args, "OO!", &robot, &PyFloat_Type, &t) || robot_arg(k, robot, &i) < 0)
        return NULL;
    if (enter(k) < 0)
        return NULL;
    frame = senses_frame(k, i, t);
    return leave(k, frame == NULL ? -1 : 0, frame);
}

static PyObject *Kernel_silent(Kernel *k, PyObject *args)
{
    PyObject *robot;
    Py_ssize_t i;
    long sensors;
    int s;
    if (!PyArg_ParseTuple(args, "Ol", &robot, &sensors) || robot_arg(k, robot, &i) < 0)
        return NULL;
    if (enter(k) < 0)
        return NULL;
    s = senses_silent(k, i, sensors);
    return leave(k, s < 0 ? -1 : 0, s < 0 ? NULL : PyBool_FromLong(s));
}

static PyObject *Kernel_apply(Kernel *k, PyObject *args)
{
    PyObject *robot, *cmd;
    Py_ssize_t i;
    double v = 0.0, omega = 0.0;
    int ok;
    if (!PyArg_ParseTuple(args, "OO", &robot, &cmd) || robot_arg(k, robot, &i) < 0)
        return NULL;
    if (enter(k) < 0)
        return NULL;
    {
        PyObject *a = getattr_s(cmd, "v"), *b = getattr_s(cmd, "omega");
        ok = (a == NULL || b == NULL) ? -1 : 0;
        if (ok == 0) {
            v = PyFloat_AsDouble(a);
            omega = PyFloat_AsDouble(b);
            ok = PyErr_Occurred() ? -1 : 0;
        }
        Py_XDECREF(a);
        Py_XDECREF(b);
    }
    if (ok == 0)
        ok = world_apply(k, i, v, omega);
    return leave(k, ok, Py_NewRef(Py_None));
}

static PyObject *Kernel_nas(Kernel *k, PyObject *unused)
{
    double nas;
    if (enter(k) < 0)
        return NULL;
    nas = world_nas(k);
    return leave(k, 0, PyFloat_FromDouble(nas));
}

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

static int Kernel_init(Kernel *k, PyObject *args, PyObject *kwds)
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
        cfg_double(cfg, "min_ticks", &k->b_min_ticks) < 0 || cfg_double(cfg, "r_col", &k->r_col) < 0 ||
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
        cfg_object(cfg, "swarm", &k->swarm) < 0)
        return -1;
    /* last: a kernel with a world is a usable kernel */
    return cfg_object(cfg, "world", &k->world);
}

static int Kernel_traverse(Kernel *k, visitproc visit, void *arg)
{
    Py_ssize_t j;
    Py_VISIT(k->world);
    Py_VISIT(k->meter);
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

static int Kernel_clear(Kernel *k)
{
    Py_ssize_t j;
    Py_CLEAR(k->world);
    Py_CLEAR(k->meter);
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

static void Kernel_dealloc(Kernel *k)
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

static PyMethodDef Kernel_methods[] = {
    {"run", (PyCFunction)Kernel_run, METH_O, "run(end_tick): step until the swarm's tick count is end_tick"},
    {"step", (PyCFunction)Kernel_step, METH_O,
     "step(external): one tick; external maps robot -> this tick's command (or None)"},
    {"frame", (PyCFunction)Kernel_frame, METH_VARARGS, "frame(i, t): robot i's SensorFrame (Senses.frame)"},
    {"silent", (PyCFunction)Kernel_silent, METH_VARARGS, "silent(i, sensors): Senses.silent"},
    {"apply", (PyCFunction)Kernel_apply, METH_VARARGS, "apply(i, command): World.apply"},
    {"nas", (PyCFunction)Kernel_nas, METH_NOARGS, "nas(): World.nas"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "kobot_simkernel.Kernel",
    .tp_doc = PyDoc_STR("Kernel(config): one swarm's world, stepped in C (see sim_hal/kernel.py)"),
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_traverse = (traverseproc)Kernel_traverse,
    .tp_clear = (inquiry)Kernel_clear,
    .tp_methods = Kernel_methods,
};

static PyObject *module_pow2(PyObject *self, PyObject *arg)
{
    double x = PyFloat_AsDouble(arg);
    if (x == -1.0 && PyErr_Occurred())
        return NULL;
    return PyFloat_FromDouble(py_pow(x, 2.0));
}

static PyMethodDef module_methods[] = {
    {"pow2", module_pow2, METH_O, "pow2(x): x ** 2 as the kernel computes it (for the tests)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "kobot_simkernel",
    "The optional compiled kernel of kobot-agent's simulator (sim_hal/kernel.py).", -1, module_methods,
};

PyMODINIT_FUNC PyInit_kobot_simkernel(void)
{
    PyObject *m;
    if (!(rounds_module() && rounds_world() && rounds_senses() && rounds_pymath())) {
        PyErr_SetString(PyExc_ImportError, "kobot_simkernel was built with floating-point contraction "
                                           "(a * b + c fused): its results would differ from Python's; "
                                           "rebuild it with -ffp-contract=off (pip install ./simkernel)");
        return NULL;
    }
    if (PyType_Ready(&KernelType) < 0)
        return NULL;
    STEP_NAME = PyUnicode_InternFromString("step");
    if (STEP_NAME == NULL)
        return NULL;
    m = PyModule_Create(&kernel_module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "API", KERNEL_API) < 0 ||
        PyModule_AddObject(m, "Kernel", Py_NewRef((PyObject *)&KernelType)) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
