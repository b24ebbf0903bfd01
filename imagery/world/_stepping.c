/* The stepping loop of one scene (imagery.world.physics.Table._simulate_scene), compiled.
 *
 * The same chipmunk calls in the same order with the same double arithmetic as the
 * Python loop it replaces, which stays the reference (tests/test_stepping.py checks the
 * two bit for bit).  Chipmunk itself is pymunk's: the functions are reached through the
 * addresses pymunk's cffi layer gives (pymunk._chipmunk_cffi, pinned by pymunk>=7,<8),
 * so nothing here links against chipmunk.  The struct layouts below are chipmunk's and
 * are checked against pymunk's cffi definitions before this module is used.
 *
 * Built with -ffp-contract=off: a fused multiply-add would round differently from
 * Python's and numpy's separate products and sums.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef struct { double x, y; } cpVect;
typedef struct { uintptr_t group; unsigned int categories, mask; } cpShapeFilter;

typedef void (*space_step_f)(void *, double);
typedef void (*set_vect_f)(void *, cpVect);
typedef void (*set_double_f)(void *, double);
typedef cpVect (*get_vect_f)(void *);
typedef double (*get_double_f)(void *);
typedef void (*set_filter_f)(void *, cpShapeFilter);
typedef void (*set_endpoints_f)(void *, cpVect, cpVect);

/* The chipmunk functions and objects of one thread's world (physics._World). */
typedef struct {
    space_step_f step;
    set_vect_f set_position, set_velocity;
    set_double_f set_angle, set_spin;
    get_vect_f get_position, get_velocity;
    get_double_f get_spin;
    set_filter_f set_filter;
    set_endpoints_f set_endpoints;
    void *space, *rake, *toy, *head, *handle;
    cpShapeFilter collides, passes_over;
} World;

/* One scene's arrays (physics._SceneData of one row) and its outputs. */
typedef struct {
    const double *pose;        /* (T, 3) */
    const uint8_t *low;        /* (T,) bool */
    const double *reach;       /* (T,) */
    const int64_t *substeps;   /* (T-1,) */
    const double *bar_margin;  /* (T-1,) */
    const double *handle_margin;
    const double *velocity;    /* (T-1, 3) */
    const double *cos, *sin;   /* (T,) */
    const uint8_t *near;       /* (T-1,) bool, for the toy resting where it starts */
    double *toy_out;           /* (T, 2) */
    uint8_t *contact_out;      /* (T,) bool */
    int64_t *simulated_out;    /* (T,) */
    volatile int64_t *contacts; /* [open rake-toy contacts, a contact began], kept by the callbacks */
    Py_ssize_t steps;
    double half_width; /* RAKE.head_width / 2 */
} Scene;

/* physics._near: whether a colliding part of the rake at step t can touch the toy at (u, v). */
static int near_at(const Scene *s, Py_ssize_t t, double u, double v) {
    const double *pose = s->pose + 3 * t;
    double cos = s->cos[t], sin = s->sin[t], reach = s->reach[t];
    double ru = u - pose[0], rv = v - pose[1];
    if (s->low[t]) {
        double across = fmin(fmax(-sin * ru + cos * rv, -s->half_width), s->half_width);
        if (hypot(ru + across * sin, rv - across * cos) < s->bar_margin[t]) return 1;
    }
    if (reach > 0) {
        double along = fmin(fmax(cos * ru + sin * rv, -reach), 0.0);
        return hypot(ru - along * cos, rv - along * sin) < s->handle_margin[t];
    }
    return 0;
}

static void simulate(const World *w, const Scene *s, double toy_u, double toy_v, double dt) {
    Py_ssize_t last = s->steps - 1, t = 0, first;
    int head_low = -1, handle_low = -1; /* unknown: set at the first simulated step */
    double handle_reach = 0.0;          /* the handle is built with no length */
    double here_u = toy_u, here_v = toy_v;
    /* ``s->near`` holds for the toy resting at (near_u, near_v) while ``given``; after the
     * toy has moved, the near steps are tested one by one for where it rests. */
    double near_u = toy_u, near_v = toy_v;
    int given = 1;
    while (t < last && !s->near[t]) t++;
    first = t = t < last ? t : 0; /* numpy's argmax of no near step */
    while (t < last) {
        if (t > first) { /* after a simulated stretch: where can the rake touch the toy next? */
            if (here_u != near_u || here_v != near_v) {
                near_u = here_u;
                near_v = here_v;
                given = 0;
            }
            Py_ssize_t next = t;
            while (next < last && !(given ? s->near[next] : near_at(s, next, near_u, near_v))) next++;
            for (Py_ssize_t r = t + 1; r <= next; r++) { /* the toy rests until then (or to the end) */
                s->toy_out[2 * r] = here_u;
                s->toy_out[2 * r + 1] = here_v;
            }
            if (next >= last) return;
            t = next;
        }
        /* Simulate until the toy rests again with no part of the rake able to touch it. */
        while (t < last) {
            int low = s->low[t] != 0;
            double reach = s->reach[t];
            if (low != head_low) {
                head_low = low;
                w->set_filter(w->head, head_low ? w->collides : w->passes_over);
            }
            if (reach != handle_reach) {
                cpVect a = {-reach, 0.0}, b = {0.0, 0.0};
                handle_reach = reach;
                w->set_endpoints(w->handle, a, b);
            }
            if ((handle_reach > 0) != handle_low) {
                handle_low = handle_reach > 0;
                w->set_filter(w->handle, handle_low ? w->collides : w->passes_over);
            }
            cpVect place = {s->pose[3 * t], s->pose[3 * t + 1]};
            cpVect move = {s->velocity[3 * t], s->velocity[3 * t + 1]};
            w->set_position(w->rake, place);
            w->set_angle(w->rake, s->pose[3 * t + 2]);
            w->set_velocity(w->rake, move);
            w->set_spin(w->rake, s->velocity[3 * t + 2]);
            /* In contact during the step: at its start, or a contact began in one of its sub-steps. */
            s->contacts[1] = s->contacts[0] > 0;
            int64_t k = s->substeps[t];
            double h = dt / (double)k;
            for (int64_t j = 0; j < k; j++) w->step(w->space, h);
            t += 1;
            s->contact_out[t] = s->contacts[1] != 0;
            s->simulated_out[t] = k;
            cpVect p = w->get_position(w->toy);
            here_u = p.x;
            here_v = p.y;
            s->toy_out[2 * t] = here_u;
            s->toy_out[2 * t + 1] = here_v;
            if (s->contacts[0] == 0 && fabs(w->get_spin(w->toy)) < 1e-4) {
                cpVect speed = w->get_velocity(w->toy);
                /* pow as Python's ``**`` computes it */
                if (sqrt(pow(speed.x, 2.0) + pow(speed.y, 2.0)) < 1e-6 && (t >= last || !near_at(s, t, here_u, here_v))) break;
            }
        }
    }
}

/* Whether a buffer's items are of ``kind``: 'd' float64, '?' bool, 'q' int64. */
static int is_kind(const Py_buffer *view, char kind) {
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (kind == 'q') return view->itemsize == 8 && (strcmp(f, "q") == 0 || strcmp(f, "l") == 0);
    return f[0] == kind && f[1] == 0;
}

/* A buffer of ``count`` items of ``kind``, C-contiguous, writable if asked. */
static int get(PyObject *obj, Py_buffer *view, Py_ssize_t count, char kind, int writable, const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0) return -1;
    if (!is_kind(view, kind) || view->len != count * view->itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of format '%c', got %zd items of format '%s'", name, count, kind,
                     view->itemsize ? view->len / view->itemsize : 0, view->format ? view->format : "B");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int to_filter(PyObject *t, cpShapeFilter *f) {
    unsigned long long group;
    unsigned int categories, mask;
    if (!PyArg_ParseTuple(t, "KII", &group, &categories, &mask)) return -1;
    f->group = (uintptr_t)group;
    f->categories = categories;
    f->mask = mask;
    return 0;
}

/* What each array argument holds: items per step, item size, one item fewer than the
 * scene's steps (per control step, not per time point), written. */
typedef struct { const char *name; Py_ssize_t per_step; char kind; int short_by_one, writable; } Slot;
static const Slot SLOTS[] = {
    {"pose", 3, 'd', 0, 0},       {"low", 1, '?', 0, 0},           {"reach", 1, 'd', 0, 0},    {"substeps", 1, 'q', 1, 0},
    {"bar_margin", 1, 'd', 1, 0}, {"handle_margin", 1, 'd', 1, 0}, {"velocity", 3, 'd', 1, 0}, {"cos", 1, 'd', 0, 0},
    {"sin", 1, 'd', 0, 0},        {"near", 1, '?', 1, 0},          {"toy_out", 2, 'd', 0, 1},  {"contact_out", 1, '?', 0, 1},
    {"simulated_out", 1, 'q', 0, 1},
};
#define N_ARRAYS ((int)(sizeof(SLOTS) / sizeof(SLOTS[0])))
#define N_ADDRESSES 15

PyDoc_STRVAR(simulate_doc,
             "simulate(addresses, collides, passes_over, contacts, pose, low, reach, substeps, bar_margin, handle_margin,\n"
             "         velocity, cos, sin, near, toy_out, contact_out, simulated_out, toy_u, toy_v, dt, half_width)\n\n"
             "One scene's stepping loop (physics.Table._simulate_scene); the arrays are one row of\n"
             "physics._SceneData and the scene's outputs, C-contiguous.");

static PyObject *py_simulate(PyObject *Py_UNUSED(self), PyObject *args) {
    PyObject *addresses, *collides, *passes_over, *contacts_obj, *arrays[N_ARRAYS];
    double toy_u, toy_v, dt;
    if (PyTuple_GET_SIZE(args) != 4 + N_ARRAYS + 4)
        return PyErr_Format(PyExc_TypeError, "simulate takes %d arguments, got %zd", 4 + N_ARRAYS + 4, PyTuple_GET_SIZE(args));
    addresses = PyTuple_GET_ITEM(args, 0);
    collides = PyTuple_GET_ITEM(args, 1);
    passes_over = PyTuple_GET_ITEM(args, 2);
    contacts_obj = PyTuple_GET_ITEM(args, 3);
    for (int i = 0; i < N_ARRAYS; i++) arrays[i] = PyTuple_GET_ITEM(args, 4 + i);
    toy_u = PyFloat_AsDouble(PyTuple_GET_ITEM(args, 4 + N_ARRAYS));
    toy_v = PyFloat_AsDouble(PyTuple_GET_ITEM(args, 5 + N_ARRAYS));
    dt = PyFloat_AsDouble(PyTuple_GET_ITEM(args, 6 + N_ARRAYS));
    double half_width = PyFloat_AsDouble(PyTuple_GET_ITEM(args, 7 + N_ARRAYS));
    if (PyErr_Occurred()) return NULL;
    if (!(isfinite(dt) && dt > 0)) return PyErr_Format(PyExc_ValueError, "dt must be a positive number");
    if (!PyTuple_Check(addresses) || PyTuple_GET_SIZE(addresses) != N_ADDRESSES)
        return PyErr_Format(PyExc_ValueError, "expected a tuple of %d addresses", N_ADDRESSES);
    void *slots[N_ADDRESSES];
    for (int i = 0; i < N_ADDRESSES; i++) {
        unsigned long long a = PyLong_AsUnsignedLongLong(PyTuple_GET_ITEM(addresses, i));
        if (PyErr_Occurred()) return NULL;
        if (a == 0) return PyErr_Format(PyExc_ValueError, "address %d is null", i);
        slots[i] = (void *)(uintptr_t)a;
    }
    World w = {
        .step = (space_step_f)slots[0], .set_position = (set_vect_f)slots[1], .set_angle = (set_double_f)slots[2],
        .set_velocity = (set_vect_f)slots[3], .set_spin = (set_double_f)slots[4], .get_position = (get_vect_f)slots[5],
        .get_spin = (get_double_f)slots[6], .get_velocity = (get_vect_f)slots[7], .set_filter = (set_filter_f)slots[8],
        .set_endpoints = (set_endpoints_f)slots[9], .space = slots[10], .rake = slots[11], .toy = slots[12],
        .head = slots[13], .handle = slots[14],
    };
    if (!PyTuple_Check(collides) || !PyTuple_Check(passes_over))
        return PyErr_Format(PyExc_TypeError, "the filters must be (group, categories, mask) tuples");
    if (to_filter(collides, &w.collides) < 0 || to_filter(passes_over, &w.passes_over) < 0) return NULL;

    Py_buffer views[N_ARRAYS], contacts;
    int held = 0;
    PyObject *result = NULL;
    if (PyObject_GetBuffer(arrays[0], &views[0], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    held = 1;
    Py_ssize_t steps = views[0].len / (3 * (Py_ssize_t)sizeof(double));
    if (!is_kind(&views[0], 'd') || views[0].len != 3 * 8 * steps || steps < 2) {
        PyErr_Format(PyExc_ValueError, "pose: expected (T, 3) float64 with T >= 2");
        goto done;
    }
    for (; held < N_ARRAYS; held++) {
        const Slot *a = &SLOTS[held];
        if (get(arrays[held], &views[held], a->per_step * (steps - a->short_by_one), a->kind, a->writable, a->name) < 0) goto done;
    }
    if (get(contacts_obj, &contacts, 2, 'q', 1, "contacts") < 0) goto done;
    Scene s = {
        .pose = views[0].buf, .low = views[1].buf, .reach = views[2].buf, .substeps = views[3].buf,
        .bar_margin = views[4].buf, .handle_margin = views[5].buf, .velocity = views[6].buf, .cos = views[7].buf,
        .sin = views[8].buf, .near = views[9].buf, .toy_out = views[10].buf, .contact_out = views[11].buf,
        .simulated_out = views[12].buf, .contacts = contacts.buf, .steps = steps, .half_width = half_width,
    };
    for (Py_ssize_t t = 0; t + 1 < steps; t++)
        if (s.substeps[t] < 1) {
            PyErr_Format(PyExc_ValueError, "substeps must be at least 1, got %lld at step %zd", (long long)s.substeps[t], t);
            PyBuffer_Release(&contacts);
            goto done;
        }
    simulate(&w, &s, toy_u, toy_v, dt);
    PyBuffer_Release(&contacts);
    result = Py_NewRef(Py_None);
done:
    for (int i = 0; i < held; i++) PyBuffer_Release(&views[i]);
    return result;
}

/* The sizes and offsets the struct declarations above give: checked against pymunk's cffi. */
static PyObject *py_layout(PyObject *Py_UNUSED(self), PyObject *Py_UNUSED(unused)) {
    return Py_BuildValue("{s:n,s:n,s:n,s:n}", "cpVect", (Py_ssize_t)sizeof(cpVect), "cpShapeFilter", (Py_ssize_t)sizeof(cpShapeFilter),
                         "cpShapeFilter.categories", (Py_ssize_t)offsetof(cpShapeFilter, categories), "cpShapeFilter.mask",
                         (Py_ssize_t)offsetof(cpShapeFilter, mask));
}

static PyMethodDef methods[] = {
    {"simulate", py_simulate, METH_VARARGS, simulate_doc},
    {"layout", py_layout, METH_NOARGS, "Sizes and offsets of the chipmunk structs as this module declares them."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_stepping", .m_doc = "The compiled stepping loop of imagery.world.physics.", .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__stepping(void) { return PyModule_Create(&module); }
