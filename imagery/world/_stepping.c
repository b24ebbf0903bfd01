/* The physics of a batch of scenes (imagery.world.stepping.simulate_reference), compiled.
 *
 * Per scene: the steps in which the rake can touch the resting toy, whether it touches it
 * at all, and the stepping loop, as the reference in Python does them, which stays the
 * specification (tests/test_stepping.py checks the two bit for bit).  The chipmunk calls
 * are the same, in the same order, with the same double arithmetic.  The distances that
 * decide which steps can touch the toy use the C library's hypot, cos and sin where the
 * reference uses numpy's or Python's, which may differ in the last bit: those distances
 * are only compared with margins that hold a slack of 1e-4 m (sweep.CONTACT_SLACK).
 *
 * Chipmunk itself is pymunk's: its functions are reached through the addresses pymunk's
 * cffi layer gives (pymunk._chipmunk_cffi, pinned by pymunk>=7,<8), so nothing here links
 * against chipmunk.  The struct layouts below are chipmunk's; stepping._compiled_loop
 * checks them against pymunk's cffi declarations before this module is used.
 *
 * Built with -ffp-contract=off: a fused multiply-add rounds differently from the separate
 * products and sums of Python and numpy.
 *
 * Holding (frames.Hold): a scene's rake held still from the step the rule decides on, its later
 * steps rewritten as that step's, as the reference does.
 *
 * Collision callbacks: while this loop runs, the rake-toy handler's begin and separate are
 * its own C functions, which count the contacts in the world's array as scene.World's Python
 * callbacks do (those are pymunk's, and cost more than the physics: cffi takes the GIL for
 * each); the handler's functions and data are given back when the batch ends.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef struct { double x, y; } cpVect;
typedef struct { uintptr_t group; unsigned int categories, mask; } cpShapeFilter;
typedef enum { CP_BODY_TYPE_DYNAMIC, CP_BODY_TYPE_KINEMATIC, CP_BODY_TYPE_STATIC } cpBodyType;

typedef void (*space_step_f)(void *, double);
typedef void (*set_vect_f)(void *, cpVect);
typedef void (*set_double_f)(void *, double);
typedef cpVect (*get_vect_f)(void *);
typedef double (*get_double_f)(void *);
typedef void (*set_filter_f)(void *, cpShapeFilter);
typedef void (*set_endpoints_f)(void *, cpVect, cpVect);
typedef void *(*space_part_f)(void *, void *); /* cpSpaceAdd...: returns the part */
typedef void (*space_remove_f)(void *, void *);
typedef void (*set_counter_f)(void *, uintptr_t);
typedef void *(*alloc_f)(void);
typedef void *(*pivot_init_f)(void *, void *, void *, cpVect, cpVect);
typedef void *(*gear_init_f)(void *, void *, void *, double, double);
typedef void (*free_f)(void *);
typedef void *(*body_init_f)(void *, double, double);
typedef void (*set_type_f)(void *, cpBodyType);
typedef void *(*get_data_f)(void *);
typedef void (*set_data_f)(void *, void *);
typedef void (*collision_f)(void *, void *, void *);
/* chipmunk's collision handler (the part of it this loop sets; checked against pymunk's cffi). */
typedef struct {
    uintptr_t type_a, type_b;
    collision_f begin, pre_solve, post_solve, separate;
    void *user_data;
} cpCollisionHandler;
typedef cpCollisionHandler *(*add_handler_f)(void *, uintptr_t, uintptr_t);

/* The chipmunk functions and objects of one thread's world (scene.World), in the order
 * of FUNCTIONS and OBJECTS below, which stepping._loop_arguments reads to give their addresses. */
static const char *FUNCTIONS[] = {
    "cpSpaceStep", "cpBodySetPosition", "cpBodySetAngle", "cpBodySetVelocity", "cpBodySetAngularVelocity",
    "cpBodyGetPosition", "cpBodyGetAngularVelocity", "cpBodyGetVelocity", "cpShapeSetFilter", "cpSegmentShapeSetEndpoints",
    "cpSpaceAddBody", "cpSpaceAddShape", "cpSpaceAddConstraint", "cpSpaceRemoveBody", "cpSpaceRemoveShape",
    "cpSpaceRemoveConstraint", "cpSpaceSetShapeIDCounter", "cpPivotJointAlloc", "cpPivotJointInit", "cpGearJointAlloc",
    "cpGearJointInit", "cpConstraintSetMaxBias", "cpConstraintSetMaxForce", "cpConstraintFree", "cpBodyInit", "cpBodySetType",
    "cpBodyGetUserData", "cpBodySetUserData", "cpSpaceSetCurrentTimeStep", "cpSpaceAddCollisionHandler",
};
/* Their C types as cffi names them: stepping._compiled_loop checks them against pymunk's. */
static const char *SIGNATURES[] = {
    "void(*)(struct cpSpace *, double)", "void(*)(struct cpBody *, struct cpVect)", "void(*)(struct cpBody *, double)",
    "void(*)(struct cpBody *, struct cpVect)", "void(*)(struct cpBody *, double)", "struct cpVect(*)(struct cpBody *)",
    "double(*)(struct cpBody *)", "struct cpVect(*)(struct cpBody *)", "void(*)(struct cpShape *, struct cpShapeFilter)",
    "void(*)(struct cpShape *, struct cpVect, struct cpVect)", "struct cpBody *(*)(struct cpSpace *, struct cpBody *)",
    "struct cpShape *(*)(struct cpSpace *, struct cpShape *)", "struct cpConstraint *(*)(struct cpSpace *, struct cpConstraint *)",
    "void(*)(struct cpSpace *, struct cpBody *)", "void(*)(struct cpSpace *, struct cpShape *)",
    "void(*)(struct cpSpace *, struct cpConstraint *)", "void(*)(struct cpSpace *, uintptr_t)", "struct cpPivotJoint *(*)()",
    "struct cpPivotJoint *(*)(struct cpPivotJoint *, struct cpBody *, struct cpBody *, struct cpVect, struct cpVect)",
    "struct cpGearJoint *(*)()", "struct cpGearJoint *(*)(struct cpGearJoint *, struct cpBody *, struct cpBody *, double, double)",
    "void(*)(struct cpConstraint *, double)", "void(*)(struct cpConstraint *, double)", "void(*)(struct cpConstraint *)",
    "struct cpBody *(*)(struct cpBody *, double, double)", "void(*)(struct cpBody *, enum cpBodyType)", "void *(*)(struct cpBody *)",
    "void(*)(struct cpBody *, void *)", "void(*)(struct cpSpace *, double)",
    "struct cpCollisionHandler *(*)(struct cpSpace *, uintptr_t, uintptr_t)",
};
static const char *OBJECTS[] = {"space", "table", "toy", "disc", "rake", "head", "handle"};
#define N_FUNCTIONS ((int)(sizeof(FUNCTIONS) / sizeof(FUNCTIONS[0])))
_Static_assert(sizeof(SIGNATURES) == sizeof(FUNCTIONS), "a signature per function");
#define N_ADDRESSES (N_FUNCTIONS + (int)(sizeof(OBJECTS) / sizeof(OBJECTS[0])))

typedef struct {
    space_step_f step;
    set_vect_f set_position;
    set_double_f set_angle;
    set_vect_f set_velocity;
    set_double_f set_spin;
    get_vect_f get_position;
    get_double_f get_spin;
    get_vect_f get_velocity;
    set_filter_f set_filter;
    set_endpoints_f set_endpoints;
    space_part_f add_body, add_shape, add_constraint;
    space_remove_f remove_body, remove_shape, remove_constraint;
    set_counter_f set_shape_counter;
    alloc_f pivot_alloc;
    pivot_init_f pivot_init;
    alloc_f gear_alloc;
    gear_init_f gear_init;
    set_double_f set_max_bias, set_max_force;
    free_f free_constraint;
    body_init_f body_init;
    set_type_f set_type;
    get_data_f get_user_data;
    set_data_f set_user_data;
    set_double_f set_time_step;
    add_handler_f add_handler;
    void *space, *table, *toy, *disc, *rake, *head, *handle;
    cpShapeFilter collides, passes_over;
    double slide_force, spin_force; /* the toy's friction joints' bounded forces */
    double toy_mass, toy_moment;
    /* [open rake-toy contacts, a contact began, a callback failed], kept by the callbacks
     * (count_begin and count_separate here; scene.World's in the reference) */
    volatile int64_t *contacts;
    void *slide, *spin; /* the current scene's friction joints, made here; NULL: none */
} World;

/* The rake-toy handler's begin and separate while this loop runs: what scene.World's do. */
static void count_begin(void *arbiter, void *space, void *data) {
    (void)arbiter, (void)space;
    volatile int64_t *contacts = data;
    contacts[0] += 1;
    contacts[1] = 1;
}

static void count_separate(void *arbiter, void *space, void *data) {
    (void)arbiter, (void)space;
    volatile int64_t *contacts = data;
    contacts[0] -= 1;
}

/* Take the current scene out of the space and free its joints: the space is empty. */
static void clear(World *w) {
    if (w->slide == NULL) return;
    w->remove_shape(w->space, w->disc);
    w->remove_shape(w->space, w->head);
    w->remove_shape(w->space, w->handle);
    w->remove_constraint(w->space, w->slide);
    w->remove_constraint(w->space, w->spin);
    w->remove_body(w->space, w->toy);
    w->remove_body(w->space, w->rake);
    w->free_constraint(w->slide);
    w->free_constraint(w->spin);
    w->slide = w->spin = NULL;
}

/* A body made new where it is, as cpBodyNew makes one (a kinematic one: as cpBodyNewKinematic),
 * with pymunk's handle given back. */
static void renew(const World *w, void *body, double mass, double moment, int kinematic) {
    void *handle = w->get_user_data(body);
    if (kinematic) w->set_type(body, CP_BODY_TYPE_DYNAMIC); /* cpBodyInit sets a mass: refused on a kinematic body */
    w->body_init(body, mass, moment);
    if (kinematic) w->set_type(body, CP_BODY_TYPE_KINEMATIC);
    w->set_user_data(body, handle);
}

/* scene.World.reset: the space emptied and refilled as a new world at a scene's start
 * (the rake at ``pose``, the toy at (u, v)): the bodies made new and new friction joints,
 * the same calls in the same order.  0, or -1 where a joint could not be allocated (the
 * space is then empty and nothing is left allocated). */
static int reset(World *w, const double *pose, double u, double v) {
    cpVect zero = {0.0, 0.0}, toy = {u, v}, rake = {pose[0], pose[1]};
    clear(w);
    w->set_shape_counter(w->space, 0);
    w->set_time_step(w->space, 0.0);
    renew(w, w->toy, w->toy_mass, w->toy_moment, 0);
    renew(w, w->rake, 0.0, 0.0, 1);
    w->set_position(w->toy, toy);
    w->set_angle(w->toy, 0.0);
    w->set_velocity(w->toy, zero);
    w->set_spin(w->toy, 0.0);
    w->set_position(w->rake, rake);
    w->set_angle(w->rake, pose[2]);
    w->set_velocity(w->rake, zero);
    w->set_spin(w->rake, 0.0);
    w->set_endpoints(w->handle, zero, zero);
    w->set_filter(w->head, w->collides);
    w->set_filter(w->handle, w->collides);
    /* Allocated here (what cpPivotJointNew2 and cpGearJointNew do) so that a failed allocation
     * is seen before chipmunk writes into it. */
    void *slide = w->pivot_alloc();
    if (slide == NULL) return -1;
    void *spin = w->gear_alloc();
    if (spin == NULL) {
        w->free_constraint(slide); /* calloc'ed: freeing it is all cpConstraintFree does to it */
        return -1;
    }
    w->slide = w->pivot_init(slide, w->table, w->toy, zero, zero);
    w->spin = w->gear_init(spin, w->table, w->toy, 0.0, 1.0);
    w->set_max_bias(w->slide, 0.0);
    w->set_max_force(w->slide, w->slide_force);
    w->set_max_bias(w->spin, 0.0);
    w->set_max_force(w->spin, w->spin_force);
    w->add_body(w->space, w->toy);
    w->add_body(w->space, w->rake);
    w->add_shape(w->space, w->disc);
    w->add_constraint(w->space, w->slide);
    w->add_constraint(w->space, w->spin);
    w->add_shape(w->space, w->head);
    w->add_shape(w->space, w->handle);
    w->contacts[0] = 0;
    return 0;
}

/* The rake's and the toy's sizes (m) and the control step (s). */
typedef struct {
    double half_width;    /* of the head bar */
    double toy_radius, head_radius, handle_radius;
    double slack;         /* sweep.CONTACT_SLACK */
    double head_touch;    /* toy_radius + head_radius + slack, as Python sums it */
    double handle_touch;  /* toy_radius + handle_radius + slack */
    double travel_unit;   /* the most a point of the rake travels in a sub-step */
    int64_t by_time;      /* the fewest sub-steps of a control step */
    double dt;
    /* frames.Hold (hold_distance 0: none): the rake held from the first step at which, touched,
     * the toy has moved hold_distance from its start in a direction more than hold_half_angle
     * from hold_carry_on; decided at the first touched step within HOLD_SLACK of the distance. */
    double hold_distance, hold_carry_on, hold_half_angle, hold_slack, hold_angle_slack;
} Geometry;

/* One scene: a row of the batch's arrays (its pose, low, reach, cos and sin rewritten from the
 * step it is held at on). */
typedef struct {
    double *pose;            /* (T, 3) angle unwrapped */
    uint8_t *low;            /* (T,) the head bar collides */
    double *reach;           /* (T,) the handle's low stretch */
    double *cos, *sin;       /* (T,) of the pose's angle (numpy's, as the reference) */
    double *toy_out;         /* (T, 2) */
    uint8_t *contact_out;    /* (T,) */
    int64_t *simulated_out;  /* (T,) */
    int64_t *held_out;       /* the step the rake is held from, -1: none */
    Py_ssize_t steps;
} Scene;

/* frames.part_distances: from (u, v) to the head bar's and the low handle's centre lines. */
static void distances(const double *pose, double cos, double sin, double reach, double half, double u, double v, double *bar, double *stick) {
    double ru = u - pose[0], rv = v - pose[1];
    double across = fmin(fmax(-sin * ru + cos * rv, -half), half);
    *bar = hypot(ru + across * sin, rv - across * cos);
    double along = fmin(fmax(cos * ru + sin * rv, -reach), 0.0);
    *stick = hypot(ru - along * cos, rv - along * sin);
}

/* The longest arm of the rake about its pose in step t: the head bar's half or the low handle. */
static double arm_at(const Scene *s, const Geometry *g, Py_ssize_t t) { return fmax(g->half_width, fmax(s->reach[t + 1], s->reach[t])); }

/* sweep.substeps for step t: enough sub-steps that no point of the rake jumps over the toy. */
static int64_t substeps_at(const Scene *s, const Geometry *g, Py_ssize_t t) {
    const double *a = s->pose + 3 * t, *b = a + 3;
    double travel = hypot(b[0] - a[0], b[1] - a[1]) + fabs(b[2] - a[2]) * arm_at(s, g, t) + fabs(s->reach[t + 1] - s->reach[t]);
    double by_travel = ceil(travel / g->travel_unit);
    return by_travel > (double)g->by_time ? (int64_t)by_travel : g->by_time;
}

/* sweep.near_steps with sweep.touch_margins, for step t: whether a colliding part of
 * the rake, starting the step at its pose, is within its margin of the toy at (u, v). */
static int near_at(const Scene *s, const Geometry *g, Py_ssize_t t, double u, double v) {
    const double *a = s->pose + 3 * t, *b = a + 3;
    double reach = s->reach[t];
    if (!s->low[t] && !(reach > 0)) return 0;
    double travel = hypot(b[0] - a[0], b[1] - a[1]);
    travel = travel + fabs(b[2] - a[2]) * arm_at(s, g, t) + fabs(s->reach[t + 1] - reach) + g->toy_radius + g->slack;
    double bar, stick;
    distances(a, s->cos[t], s->sin[t], reach, g->half_width, u, v, &bar, &stick);
    return (bar < travel + g->head_radius && s->low[t]) || (stick < travel + g->handle_radius && reach > 0);
}

/* sweep.touches for step t: whether a colliding part touches the toy resting at (u, v) at
 * one of the step's sub-step poses (the rake moves linearly from one control pose to the next). */
static int touches_at(const Scene *s, const Geometry *g, Py_ssize_t t, double u, double v) {
    const double *a = s->pose + 3 * t, *b = a + 3;
    int64_t k = substeps_at(s, g, t);
    double reach = s->reach[t];
    for (int64_t i = 0; i <= k; i++) {
        double f = (double)i / (double)k, pose[3], bar, stick;
        for (int c = 0; c < 3; c++) pose[c] = a[c] + (b[c] - a[c]) * f;
        distances(pose, cos(pose[2]), sin(pose[2]), reach, g->half_width, u, v, &bar, &stick);
        if ((bar < g->head_touch && s->low[t]) || (stick < g->handle_touch && reach > 0)) return 1;
    }
    return 0;
}

/* The first step from t on in which the rake can touch the toy at (u, v); the last step if none. */
static Py_ssize_t next_near(const Scene *s, const Geometry *g, Py_ssize_t t, double u, double v) {
    Py_ssize_t last = s->steps - 1;
    while (t < last && !near_at(s, g, t, u, v)) t++;
    return t;
}

/* Whether the rake touches the toy resting at (u, v) in any step (tested in its near steps). */
static int touched(const Scene *s, const Geometry *g, double u, double v) {
    for (Py_ssize_t t = next_near(s, g, 0, u, v); t < s->steps - 1; t = next_near(s, g, t + 1, u, v))
        if (touches_at(s, g, t, u, v)) return 1;
    return 0;
}

/* frames.Hold.decides and .holds for the toy displaced by (du, dv): 0 not yet, 1 decided: not
 * held, 2 decided: held. */
static int hold_decision(const Geometry *g, double du, double dv) {
    double d = hypot(du, dv);
    if (!(d >= g->hold_distance - g->hold_slack)) return 0;
    double off = fabs(remainder(atan2(dv, du) - g->hold_carry_on, 2.0 * M_PI));
    return d >= g->hold_distance + g->hold_slack && off > g->hold_half_angle + g->hold_angle_slack ? 2 : 1;
}

/* The rake held from step t on: the scene's later steps are step t's. */
static void hold_from(const Scene *s, Py_ssize_t t) {
    for (Py_ssize_t r = t + 1; r < s->steps; r++) {
        memcpy(s->pose + 3 * r, s->pose + 3 * t, 3 * sizeof(double));
        s->low[r] = s->low[t];
        s->reach[r] = s->reach[t];
        s->cos[r] = s->cos[t];
        s->sin[r] = s->sin[t];
    }
    *s->held_out = t;
}

/* stepping._simulate_scene: step the scene where something can happen, in a space reset
 * to its start.  The toy rests at (u, v) until the rake first comes near. */
static void simulate(const World *w, const Scene *s, const Geometry *g, double u, double v) {
    Py_ssize_t last = s->steps - 1, t = next_near(s, g, 0, u, v);
    int head_low = -1, handle_low = -1; /* unknown: set at the first simulated step */
    double handle_reach = 0.0;          /* the handle is built with no length */
    double here_u = u, here_v = v;
    Py_ssize_t first = t;
    int undecided = g->hold_distance > 0, touched_yet = 0; /* the hold */
    while (t < last) {
        if (t > first) { /* after a simulated stretch: where can the rake touch the toy next? */
            Py_ssize_t next = next_near(s, g, t, here_u, here_v);
            for (Py_ssize_t r = t + 1; r <= next; r++) { /* the toy rests until then (or to the end) */
                s->toy_out[2 * r] = here_u;
                s->toy_out[2 * r + 1] = here_v;
            }
            if (next >= last) return;
            t = next;
        }
        /* Simulate until the toy rests again with no part of the rake able to touch it. */
        while (t < last) {
            const double *pose = s->pose + 3 * t;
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
            /* Placed at its pose and driven by velocity to the next: numpy's diff / dt. */
            cpVect place = {pose[0], pose[1]};
            cpVect move = {(pose[3] - pose[0]) / g->dt, (pose[4] - pose[1]) / g->dt};
            w->set_position(w->rake, place);
            w->set_angle(w->rake, pose[2]);
            w->set_velocity(w->rake, move);
            w->set_spin(w->rake, (pose[5] - pose[2]) / g->dt);
            /* In contact during the step: at its start, or a contact began in one of its sub-steps. */
            w->contacts[1] = w->contacts[0] > 0;
            int64_t k = substeps_at(s, g, t);
            double h = g->dt / (double)k;
            for (int64_t j = 0; j < k; j++) w->step(w->space, h);
            if (w->contacts[2]) return; /* a collision callback failed: the rollout raises it */
            t += 1;
            s->contact_out[t] = w->contacts[1] != 0;
            s->simulated_out[t] = k;
            cpVect p = w->get_position(w->toy);
            here_u = p.x;
            here_v = p.y;
            s->toy_out[2 * t] = here_u;
            s->toy_out[2 * t + 1] = here_v;
            touched_yet |= s->contact_out[t];
            if (undecided && touched_yet) {
                int decision = hold_decision(g, here_u - u, here_v - v);
                if (decision) undecided = 0;
                if (decision == 2) hold_from(s, t);
            }
            if (w->contacts[0] == 0 && fabs(w->get_spin(w->toy)) < 1e-4) {
                cpVect speed = w->get_velocity(w->toy);
                /* pow as Python's ``**`` computes it */
                if (sqrt(pow(speed.x, 2.0) + pow(speed.y, 2.0)) < 1e-6 && (t >= last || !near_at(s, g, t, here_u, here_v))) break;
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
    if (!PyTuple_Check(t)) {
        PyErr_SetString(PyExc_TypeError, "a filter must be a (group, categories, mask) tuple");
        return -1;
    }
    if (!PyArg_ParseTuple(t, "KII", &group, &categories, &mask)) return -1;
    f->group = (uintptr_t)group;
    f->categories = categories;
    f->mask = mask;
    return 0;
}

/* The array arguments: name, items per sample and time point (per control step where
 * ``short_by_one``: one fewer), format, written. */
typedef struct { const char *name; Py_ssize_t per_step; char kind; int short_by_one, writable; } Slot;
static const Slot SLOTS[] = {
    {"toy0", 2, 'd', -1, 0},     {"pose", 3, 'd', 0, 1},          {"low", 1, '?', 0, 1},  {"reach", 1, 'd', 0, 1},
    {"cos", 1, 'd', 0, 1},       {"sin", 1, 'd', 0, 1},           {"toy_out", 2, 'd', 0, 1},
    {"contact_out", 1, '?', 0, 1}, {"simulated_out", 1, 'q', 0, 1}, {"held_out", 1, 'q', -1, 1},
};
#define N_ARRAYS ((int)(sizeof(SLOTS) / sizeof(SLOTS[0])))
/* The length of the world's contacts array: [open contacts, a contact began, a callback failed]. */
#define N_CONTACTS 3

/* The addresses of FUNCTIONS and OBJECTS, from a dict naming each (nothing else). */
static int to_addresses(PyObject *addresses, void **slots) {
    if (!PyDict_Check(addresses) || PyDict_GET_SIZE(addresses) != N_ADDRESSES) {
        PyErr_Format(PyExc_ValueError, "addresses must be a dict of the %d names in FUNCTIONS and OBJECTS", N_ADDRESSES);
        return -1;
    }
    for (int i = 0; i < N_ADDRESSES; i++) {
        const char *name = i < N_FUNCTIONS ? FUNCTIONS[i] : OBJECTS[i - N_FUNCTIONS];
        PyObject *value = PyDict_GetItemString(addresses, name); /* borrowed */
        if (value == NULL) {
            PyErr_Format(PyExc_ValueError, "addresses: no address for %s", name);
            return -1;
        }
        unsigned long long a = PyLong_AsUnsignedLongLong(value);
        if (PyErr_Occurred()) return -1;
        if (a == 0) {
            PyErr_Format(PyExc_ValueError, "addresses: %s is null", name);
            return -1;
        }
        slots[i] = (void *)(uintptr_t)a;
    }
    return 0;
}

PyDoc_STRVAR(simulate_doc,
             "simulate(*, addresses, collision_types, collides, passes_over, contacts, slide_force, spin_force, toy_mass, toy_moment,\n"
             "         half_width, toy_radius, head_radius, handle_radius, slack, travel_unit, by_time, dt,\n"
             "         hold, toy0, pose, low, reach, cos, sin, toy_out, contact_out, simulated_out, held_out)\n\n"
             "The physics of a batch of B scenes of T time points (stepping.simulate_reference); keyword\n"
             "arguments only.  addresses: a dict of the addresses of FUNCTIONS in pymunk's cffi layer and of\n"
             "the world's OBJECTS, by name; its space must be empty (scene.World.clear) and is empty again\n"
             "on return.  collision_types: the toy's and the rake's (their handler counts the contacts\n"
             "here, and is given its own functions back on return).  collides, passes_over: shape filters as (group, categories, mask), the second\n"
             "with no mask; contacts: the world's int64 [open contacts, a contact began, a callback failed];\n"
             "slide_force, spin_force: the toy's friction joints' maximum force and torque; toy_mass,\n"
             "toy_moment: its body's; half_width (of the head bar), toy_radius, head_radius, handle_radius,\n"
             "slack, travel_unit (the most a point of the rake travels in a sub-step): metres; by_time: the\n"
             "fewest sub-steps of a control step.  hold: (distance, carry_on, half_angle, slack, angle_slack)\n"
             "of frames.Hold, distance 0 for none.  Arrays C-contiguous: toy0 (B, 2), pose (B, T, 3), low (B, T)\n"
             "bool, reach (B, T), cos and sin (B, T), rewritten from a held scene's hold on; written: toy_out\n"
             "(B, T, 2) holding the resting toy, contact_out (B, T) bool and simulated_out (B, T) int64 holding\n"
             "zeros, held_out (B,) int64 holding -1.  A callback that fails\n"
             "(contacts[2] set) stops the batch after that control step.  MemoryError where chipmunk could\n"
             "not allocate a scene's joints.");

static PyObject *py_simulate(PyObject *Py_UNUSED(self), PyObject *args, PyObject *kwargs) {
    static char *keywords[] = {
        "addresses", "collision_types", "collides", "passes_over", "contacts", "slide_force", "spin_force", "toy_mass", "toy_moment",
        "half_width", "toy_radius", "head_radius", "handle_radius", "slack", "travel_unit", "by_time", "dt",
        "hold", "toy0", "pose", "low", "reach", "cos", "sin", "toy_out", "contact_out", "simulated_out", "held_out", NULL,
    };
    PyObject *addresses, *collides, *passes_over, *contacts_obj, *arrays[N_ARRAYS];
    World w;
    Geometry g;
    Py_ssize_t toy_type, rake_type;
    long long by_time;
    double dt;
    if (PyTuple_GET_SIZE(args) != 0) return PyErr_Format(PyExc_TypeError, "simulate takes keyword arguments only (got %zd positional)", PyTuple_GET_SIZE(args));
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "O(nn)OOOddddddddddLd(ddddd)OOOOOOOOOO:simulate", keywords, &addresses, &toy_type, &rake_type, &collides,
                                     &passes_over, &contacts_obj, &w.slide_force, &w.spin_force, &w.toy_mass, &w.toy_moment, &g.half_width,
                                     &g.toy_radius, &g.head_radius, &g.handle_radius, &g.slack, &g.travel_unit, &by_time, &dt,
                                     &g.hold_distance, &g.hold_carry_on, &g.hold_half_angle, &g.hold_slack, &g.hold_angle_slack,
                                     &arrays[0], &arrays[1], &arrays[2], &arrays[3], &arrays[4], &arrays[5], &arrays[6], &arrays[7],
                                     &arrays[8], &arrays[9]))
        return NULL;
    if (!(isfinite(dt) && dt > 0)) return PyErr_Format(PyExc_ValueError, "dt must be a positive number");
    if (by_time < 1) return PyErr_Format(PyExc_ValueError, "by_time must be at least 1 sub-step, got %lld", by_time);
    const double holding[] = {g.hold_distance, g.hold_carry_on, g.hold_half_angle, g.hold_slack, g.hold_angle_slack};
    for (int i = 0; i < 5; i++)
        if (!isfinite(holding[i]) || (i != 1 && holding[i] < 0)) return PyErr_Format(PyExc_ValueError, "hold must be five finite numbers, all but carry_on non-negative");
    const char *positive[] = {"toy_mass", "toy_moment", "half_width", "toy_radius", "head_radius", "handle_radius", "slack", "travel_unit"};
    const double values[] = {w.toy_mass, w.toy_moment, g.half_width, g.toy_radius, g.head_radius, g.handle_radius, g.slack, g.travel_unit};
    for (int i = 0; i < (int)(sizeof(values) / sizeof(values[0])); i++)
        if (!(isfinite(values[i]) && values[i] > 0)) return PyErr_Format(PyExc_ValueError, "%s must be a positive number", positive[i]);
    /* A frictionless table (TableConfig.table_friction = 0) holds the toy with no force. */
    if (!(isfinite(w.slide_force) && w.slide_force >= 0 && isfinite(w.spin_force) && w.spin_force >= 0))
        return PyErr_Format(PyExc_ValueError, "slide_force and spin_force must be non-negative numbers");
    g.head_touch = g.toy_radius + g.head_radius + g.slack;
    g.handle_touch = g.toy_radius + g.handle_radius + g.slack;
    g.by_time = by_time;
    g.dt = dt;

    void *slots[N_ADDRESSES];
    if (to_addresses(addresses, slots) < 0) return NULL;
    int i = 0;
    w.step = (space_step_f)slots[i++];
    w.set_position = (set_vect_f)slots[i++];
    w.set_angle = (set_double_f)slots[i++];
    w.set_velocity = (set_vect_f)slots[i++];
    w.set_spin = (set_double_f)slots[i++];
    w.get_position = (get_vect_f)slots[i++];
    w.get_spin = (get_double_f)slots[i++];
    w.get_velocity = (get_vect_f)slots[i++];
    w.set_filter = (set_filter_f)slots[i++];
    w.set_endpoints = (set_endpoints_f)slots[i++];
    w.add_body = (space_part_f)slots[i++];
    w.add_shape = (space_part_f)slots[i++];
    w.add_constraint = (space_part_f)slots[i++];
    w.remove_body = (space_remove_f)slots[i++];
    w.remove_shape = (space_remove_f)slots[i++];
    w.remove_constraint = (space_remove_f)slots[i++];
    w.set_shape_counter = (set_counter_f)slots[i++];
    w.pivot_alloc = (alloc_f)slots[i++];
    w.pivot_init = (pivot_init_f)slots[i++];
    w.gear_alloc = (alloc_f)slots[i++];
    w.gear_init = (gear_init_f)slots[i++];
    w.set_max_bias = (set_double_f)slots[i++];
    w.set_max_force = (set_double_f)slots[i++];
    w.free_constraint = (free_f)slots[i++];
    w.body_init = (body_init_f)slots[i++];
    w.set_type = (set_type_f)slots[i++];
    w.get_user_data = (get_data_f)slots[i++];
    w.set_user_data = (set_data_f)slots[i++];
    w.set_time_step = (set_double_f)slots[i++];
    w.add_handler = (add_handler_f)slots[i++];
    _Static_assert(N_FUNCTIONS == 30, "a slot per function, in the order of FUNCTIONS");
    w.space = slots[i++];
    w.table = slots[i++];
    w.toy = slots[i++];
    w.disc = slots[i++];
    w.rake = slots[i++];
    w.head = slots[i++];
    w.handle = slots[i++];
    w.slide = w.spin = NULL;
    if (to_filter(collides, &w.collides) < 0 || to_filter(passes_over, &w.passes_over) < 0) return NULL;
    if (w.collides.mask == 0 || w.passes_over.mask != 0)
        return PyErr_Format(PyExc_ValueError, "collides must have a mask and passes_over none (swapped?)");

    Py_buffer views[N_ARRAYS], contacts;
    int held = 0, have_contacts = 0, failed = 0;
    PyObject *result = NULL;
    /* The batch's shape from pose (B, T, 3) and toy0 (B, 2). */
    Py_ssize_t batch, steps;
    {
        Py_buffer toy0, pose;
        if (PyObject_GetBuffer(arrays[0], &toy0, PyBUF_ND) < 0) return NULL;
        batch = toy0.ndim == 2 && toy0.shape[1] == 2 ? toy0.shape[0] : -1;
        PyBuffer_Release(&toy0);
        if (PyObject_GetBuffer(arrays[1], &pose, PyBUF_ND) < 0) return NULL;
        steps = pose.ndim == 3 && pose.shape[0] == batch && pose.shape[2] == 3 ? pose.shape[1] : -1;
        PyBuffer_Release(&pose);
        if (batch < 0 || steps < 2) return PyErr_Format(PyExc_ValueError, "expected toy0 (B, 2) and pose (B, T, 3) with T >= 2");
    }
    for (; held < N_ARRAYS; held++) {
        const Slot *a = &SLOTS[held];
        Py_ssize_t count = a->short_by_one < 0 ? a->per_step * batch : a->per_step * batch * (steps - a->short_by_one);
        if (get(arrays[held], &views[held], count, a->kind, a->writable, a->name) < 0) goto done;
    }
    if (get(contacts_obj, &contacts, N_CONTACTS, 'q', 1, "contacts") < 0) goto done;
    have_contacts = 1;
    w.contacts = contacts.buf;
    const double *toy0 = views[0].buf;
    if (toy_type < 0 || rake_type < 0) {
        PyErr_SetString(PyExc_ValueError, "collision_types must be two non-negative integers");
        goto done;
    }
    cpCollisionHandler *handler = w.add_handler(w.space, (uintptr_t)toy_type, (uintptr_t)rake_type);
    cpCollisionHandler given = *handler;
    handler->begin = count_begin;
    handler->separate = count_separate;
    handler->user_data = (void *)w.contacts;
    /* Without the GIL: another thread may run meanwhile (each thread has its own world,
     * scene.World); pymunk's collision callbacks take the GIL themselves, as they do
     * when its cffi layer calls chipmunk (cffi releases the GIL around a C call). */
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = 0; b < batch && !w.contacts[2]; b++) {
        Scene s = {
            .pose = (double *)views[1].buf + 3 * steps * b,
            .low = (uint8_t *)views[2].buf + steps * b,
            .reach = (double *)views[3].buf + steps * b,
            .cos = (double *)views[4].buf + steps * b,
            .sin = (double *)views[5].buf + steps * b,
            .toy_out = (double *)views[6].buf + 2 * steps * b,
            .contact_out = (uint8_t *)views[7].buf + steps * b,
            .simulated_out = (int64_t *)views[8].buf + steps * b,
            .held_out = (int64_t *)views[9].buf + b,
            .steps = steps,
        };
        double u = toy0[2 * b], v = toy0[2 * b + 1];
        if (!touched(&s, &g, u, v)) continue; /* the toy stays where it is: no scene built */
        if (reset(&w, s.pose, u, v) < 0) {
            failed = 1;
            break;
        }
        simulate(&w, &s, &g, u, v);
    }
    clear(&w);
    Py_END_ALLOW_THREADS
    handler->begin = given.begin;
    handler->separate = given.separate;
    handler->user_data = given.user_data;
    if (failed) {
        PyErr_SetString(PyExc_MemoryError, "chipmunk could not allocate a scene's friction joints");
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    if (have_contacts) PyBuffer_Release(&contacts);
    for (int i = 0; i < held; i++) PyBuffer_Release(&views[i]);
    return result;
}

/* The sizes and offsets the struct declarations above give: checked against pymunk's cffi. */
static PyObject *py_layout(PyObject *Py_UNUSED(self), PyObject *Py_UNUSED(unused)) {
    return Py_BuildValue("{s:n,s:n,s:n,s:n,s:n,s:i,s:i,s:n,s:n,s:n}", "cpVect", (Py_ssize_t)sizeof(cpVect), "cpShapeFilter", (Py_ssize_t)sizeof(cpShapeFilter),
                         "cpShapeFilter.categories", (Py_ssize_t)offsetof(cpShapeFilter, categories), "cpShapeFilter.mask",
                         (Py_ssize_t)offsetof(cpShapeFilter, mask), "cpBodyType", (Py_ssize_t)sizeof(cpBodyType), "CP_BODY_TYPE_DYNAMIC",
                         (int)CP_BODY_TYPE_DYNAMIC, "CP_BODY_TYPE_KINEMATIC", (int)CP_BODY_TYPE_KINEMATIC,
                         "cpCollisionHandler.beginFunc", (Py_ssize_t)offsetof(cpCollisionHandler, begin),
                         "cpCollisionHandler.separateFunc", (Py_ssize_t)offsetof(cpCollisionHandler, separate),
                         "cpCollisionHandler.userData", (Py_ssize_t)offsetof(cpCollisionHandler, user_data));
}

static PyObject *names(const char **list, Py_ssize_t n) {
    PyObject *t = PyTuple_New(n);
    for (Py_ssize_t i = 0; t != NULL && i < n; i++) {
        PyObject *name = PyUnicode_FromString(list[i]);
        if (name == NULL) {
            Py_CLEAR(t);
            break;
        }
        PyTuple_SET_ITEM(t, i, name);
    }
    return t;
}

static PyMethodDef methods[] = {
    {"simulate", (PyCFunction)(void (*)(void))py_simulate, METH_VARARGS | METH_KEYWORDS, simulate_doc},
    {"layout", py_layout, METH_NOARGS, "Sizes and offsets of the chipmunk structs, and the body types, as this module declares them."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_stepping", .m_doc = "The compiled stepping loop of imagery.world.stepping.", .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__stepping(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    const char **lists[] = {FUNCTIONS, SIGNATURES, OBJECTS};
    const char *attributes[] = {"FUNCTIONS", "SIGNATURES", "OBJECTS"};
    Py_ssize_t sizes[] = {N_FUNCTIONS, N_FUNCTIONS, N_ADDRESSES - N_FUNCTIONS};
    for (int i = 0; i < 3; i++) {
        PyObject *t = names(lists[i], sizes[i]);
        int failed = t == NULL || PyModule_AddObjectRef(m, attributes[i], t) < 0;
        Py_XDECREF(t);
        if (failed) {
            Py_DECREF(m);
            return NULL;
        }
    }
    return m;
}
