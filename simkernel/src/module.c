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
        stuck_sample(k, t);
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
        stuck_waited(k, i, t);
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
    if (kernel_pull(k) < 0) {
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
        if (kernel_push(k) < 0)
            PyErr_Clear();
        PyErr_Restore(type, value, tb);
        return NULL;
    }
    if (kernel_push(k) < 0) {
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
        PyObject *a = PyObject_GetAttrString(cmd, "v"), *b = PyObject_GetAttrString(cmd, "omega");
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
    if (!(rounds_module() && rounds_config() && rounds_sync() && rounds_world() && rounds_senses() &&
          rounds_pymath())) {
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
