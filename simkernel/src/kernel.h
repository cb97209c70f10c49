/* The compiled kernel of kobot-agent's simulator: shared declarations.
 *
 * Every function here mirrors one in sim_hal/world.py or sim_hal/sensing.py, with the same
 * floating-point operations in the same order, so that the results are bit-identical to the
 * pure-Python simulator (build flags in setup.py: -O2 -ffp-contract=off, no fast-math, and
 * the libm functions Python calls are called, never folded into builtins).
 */
#ifndef KOBOT_SIMKERNEL_H
#define KOBOT_SIMKERNEL_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>

/* Bumped whenever the kernel's behaviour or its interface with sim_hal/kernel.py changes. */
#define KERNEL_API 2

typedef struct {
    PyObject_HEAD
    /* --- world (sim_hal/world.py) --- */
    Py_ssize_t n;
    double width, height, dt, radius, max_speed, max_turn, half_speed, per_cell;
    long ny, ncells;
    long block[9];
    double *x, *y, *th, *ux, *uy;   /* true poses and the heading's cos and sin */
    double *ox, *oy, *oth, *ocos, *osin; /* odometry and the cos and sin of its heading */
    char *turning;
    long *cell;                     /* grid cell of each robot */
    long *head, *next, *prev;       /* per cell, its robots (a doubly linked list) */
    long *crowd;                    /* per cell, the robots in its 3 x 3 block */
    char *inner;                    /* per cell: its block is searched (Python's blocks[c] != []) */
    long world_tick;
    /* cue */
    double cue_x, cue_y, cue_radius, cue_radius2, cue_peak, cue_k;
    /* odometry noise: the draws are the Python OdometryNoise's own */
    int turns_active, drift_active;
    PyObject *noise;
    /* blocked meter (BlockedMeter) */
    long *run, *last;
    long b_ticks, b_episodes;
    double b_longest, b_min_ticks;
    /* stuck meter (sim_hal/stuck.py StuckMeter): the open stretch per robot, the totals */
    double *s_ax, *s_ay, *s_t0, *s_tl;
    char *s_waited;
    double s_total, s_longest, s_r2, s_min;
    long s_episodes;
    /* --- senses (sim_hal/sensing.py) --- */
    double r_col, robot_reach2, wall_reach, floor_offset, half_fov, lm_range2, lm_cell;
    long lm_ny, lm_ncells;
    double sector, tau, pi, half_pi, angles[8];
    Py_ssize_t nlm;
    double *lm_x, *lm_y, *lm_nx, *lm_ny_, *lm_yaw; /* lm_yaw: atan2(ny, nx) */
    PyObject **lm_id;
    long *cand_start, *cand_idx;    /* per landmark cell, its candidates (CSR) */
    long silent_proximity, silent_camera, silent_floor;
    /* --- swarm (sim_hal/swarm.py) --- */
    long ticks;
    int cue_moved, has_change, exact;
    double change_time, move_x, move_y, next_sample, interval;
    char *external;
    PyObject *ext_list;             /* the external robots, as Python ints */
    double *cv, *comega, *cuntil;   /* each robot's current command, decoded */
    long *csilent;
    PyObject **ccmd;                /* and the command object it was decoded from (owned) */
    char *dirty;                    /* pose, odometry or turning changed since the last push */
    char *mdirty;                   /* blocked-meter state changed since the last push */
    char *sdirty;                   /* stuck-meter state changed since the last push */
    int busy;
    /* Python objects */
    PyObject *world, *meter, *stuck, *swarm;
    PyObject *controllers, *rngs, *commands, *samples; /* the swarm's lists, fetched at each pull */
    PyTypeObject *SensorFrame, *Pose, *ProximityReading, *LandmarkSighting, *MotionCommand;
    PyObject *CLEAR, *NOTHING, *DARK_FLOOR, *NO_LANDMARKS, *OBSTACLE, *ROBOT, *STOP;
} Kernel;

/* Each source file defines one of these: 1 when a * b + c is rounded twice, as Python rounds it
 * (0: the file was compiled with floating-point contraction, and the module refuses to load). */
#define DEFINE_CONTRACTION_CHECK(name)                                                             \
    int name(void)                                                                                 \
    {                                                                                              \
        volatile double a = 1.0 + 0x1p-30, b = 1.0 - 0x1p-30, c = -1.0;                            \
        double x = a, y = b, z = c;                                                                \
        return x * y + z == 0.0; /* fused: -2^-60 */                                               \
    }
int rounds_module(void);
int rounds_config(void);
int rounds_sync(void);
int rounds_world(void);
int rounds_senses(void);
int rounds_pymath(void);

/* pymath.c: Python's float semantics */
double py_mod(double vx, double wx);
double py_floordiv(double vx, double wx);
double py_atan2(double y, double x);
double py_pow(double x, double y);

/* a % b for Python ints (b > 0): never negative */
static inline long py_imod(long a, long b)
{
    long m = a % b;
    return m < 0 ? m + b : m;
}

/* min(a, b) and max(a, b): the first argument unless the second is strictly beyond it */
static inline double py_min(double a, double b)
{
    return b < a ? b : a;
}

static inline double py_max(double a, double b)
{
    return b > a ? b : a;
}

/* world.c */
void grid_enter(Kernel *k, Py_ssize_t i, long c);
int world_apply(Kernel *k, Py_ssize_t i, double v, double omega);
double world_nas(Kernel *k);
void set_heading(Kernel *k, Py_ssize_t i, double theta);
double cue_intensity(Kernel *k, double px, double py);
void stuck_waited(Kernel *k, Py_ssize_t i, double t);
void stuck_sample(Kernel *k, double t);

/* senses.c */
int senses_silent(Kernel *k, Py_ssize_t i, long sensors); /* 1 silent, 0 not, -1 error */
PyObject *senses_frame(Kernel *k, Py_ssize_t i, PyObject *t);

/* sync.c: the Python World and Swarm as the view */
int set_command(Kernel *k, Py_ssize_t i, PyObject *cmd, int store);
int kernel_pull(Kernel *k);
int kernel_push(Kernel *k);

/* config.c: set-up from sim_hal/kernel.py's configuration dict, and the GC life cycle */
int Kernel_init(Kernel *k, PyObject *args, PyObject *kwds);
int Kernel_traverse(Kernel *k, visitproc visit, void *arg);
int Kernel_clear(Kernel *k);
void Kernel_dealloc(Kernel *k);

/* a NamedTuple instance of ``type`` from ``n`` new references (stolen), as tuple.__new__ does */
PyObject *make_tuple(PyTypeObject *type, Py_ssize_t n, PyObject **items);

#endif
