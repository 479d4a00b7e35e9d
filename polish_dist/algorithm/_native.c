/* The search's two inner loops in C: stepping a node's K children, and walking the tree.
 *
 * Both do exactly what their Python versions do (snapshot_env.SnapshotEnv._expand_fast and
 * search.mcts.MCTS._select / simulate's backup), operation for operation in IEEE double
 * arithmetic, so results are bit-identical (tests/test_native.py); the extension is built with
 * -ffp-contract=off so no multiply-add is fused. MuJoCo is reached through function pointers
 * taken from the libmujoco the `mujoco` package already loaded, so this file needs neither
 * MuJoCo's headers nor linking against it, and can't mix two MuJoCo builds.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef void (*set_state_fn)(const void *m, void *d, const double *state, int spec);
typedef void (*get_state_fn)(const void *m, const void *d, double *state, int spec);
typedef void (*step_fn)(const void *m, void *d);

/* ------------------------------------------------------------------ K-child expansion */

typedef struct {
    set_state_fn set_state;
    get_state_fn get_state;
    step_fn step;
    step_fn rne_post_constraint; /* NULL unless the env reads contact forces */
    const void *m;
    void *d;
    double *ctrl, *xpos, *xipos, *cfrc_ext; /* views into mjData, fixed for its lifetime */
    Py_ssize_t nu, nbody, nphysics;
    int frame_skip, spec;
} Stepper;

static void free_capsule(PyObject *capsule) {
    free(PyCapsule_GetPointer(capsule, PyCapsule_GetName(capsule)));
}

static void *as_pointer(PyObject *o) { return o == Py_None ? NULL : PyLong_AsVoidPtr(o); }

static PyObject *make_stepper(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 15) {
        PyErr_SetString(PyExc_TypeError, "make_stepper takes 15 arguments");
        return NULL;
    }
    Stepper *s = calloc(1, sizeof(Stepper));
    if (!s) return PyErr_NoMemory();
    s->set_state = (set_state_fn)as_pointer(args[0]);
    s->get_state = (get_state_fn)as_pointer(args[1]);
    s->step = (step_fn)as_pointer(args[2]);
    s->rne_post_constraint = (step_fn)as_pointer(args[3]);
    s->m = as_pointer(args[4]);
    s->d = as_pointer(args[5]);
    s->ctrl = as_pointer(args[6]);
    s->xpos = as_pointer(args[7]);
    s->xipos = as_pointer(args[8]);
    s->cfrc_ext = as_pointer(args[9]);
    s->nu = PyLong_AsSsize_t(args[10]);
    s->nbody = PyLong_AsSsize_t(args[11]);
    s->nphysics = PyLong_AsSsize_t(args[12]);
    s->frame_skip = (int)PyLong_AsLong(args[13]);
    s->spec = (int)PyLong_AsLong(args[14]);
    if (PyErr_Occurred()) {
        free(s);
        return NULL;
    }
    if (!s->set_state || !s->get_state || !s->step || !s->m || !s->d || !s->ctrl) {
        free(s);
        PyErr_SetString(PyExc_ValueError, "make_stepper: a required pointer is null");
        return NULL;
    }
    PyObject *capsule = PyCapsule_New(s, "polish_dist.stepper", free_capsule);
    if (!capsule) free(s);
    return capsule;
}

/* A writable (or read-only) C-contiguous float64 buffer of exactly `count` doubles. */
static int get_doubles(PyObject *o, Py_buffer *view, Py_ssize_t count, int writable,
                       const char *what) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, view, flags) < 0) return -1;
    if (view->itemsize != 8 || !view->format || strcmp(view->format, "d") != 0 ||
        view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous float64 values", what,
                     count);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* step_children(stepper, parent_physics, actions (K, nu), out_physics (K, nphysics),
 *               out_derived (K, 6 nbody), out_cfrc (K, nbody, 6) or None, physics_only)
 * For each action: restore the parent, set the control, mj_step frame_skip times, and (unless
 * physics_only, the benchmark's ceiling) keep the child's state, body positions and contact
 * forces: the loop of SnapshotEnv._expand_fast. parent_physics is one state (a node's K
 * children) or K states, row i stepped with action i (K rollouts advanced in lockstep). */
static PyObject *step_children(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "step_children takes 7 arguments");
        return NULL;
    }
    Stepper *s = PyCapsule_GetPointer(args[0], "polish_dist.stepper");
    if (!s) return NULL;
    int physics_only = PyObject_IsTrue(args[6]);
    Py_buffer parent, actions, physics = {0}, derived = {0}, cfrc = {0};
    if (PyObject_GetBuffer(args[2], &actions, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    Py_ssize_t k = actions.len / (8 * (s->nu > 0 ? s->nu : 1));
    int ok = strcmp(actions.format, "d") == 0 && actions.len == k * s->nu * 8;
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "actions: expected (K, nu) contiguous float64");
        PyBuffer_Release(&actions);
        return NULL;
    }
    if (PyObject_GetBuffer(args[1], &parent, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyBuffer_Release(&actions);
        return NULL;
    }
    /* one parent for all K, or one per action */
    Py_ssize_t parent_stride = parent.len == k * s->nphysics * 8 && k > 1 ? s->nphysics : 0;
    if (strcmp(parent.format, "d") != 0 ||
        (parent.len != s->nphysics * 8 && parent.len != k * s->nphysics * 8)) {
        PyErr_Format(PyExc_ValueError, "parent_physics: expected %zd or K * %zd contiguous "
                     "float64 values", s->nphysics, s->nphysics);
        PyBuffer_Release(&actions);
        PyBuffer_Release(&parent);
        return NULL;
    }
    int want_cfrc = !physics_only && s->rne_post_constraint != NULL;
    if (!physics_only) {
        ok = get_doubles(args[3], &physics, k * s->nphysics, 1, "out_physics") == 0;
        if (ok) ok = get_doubles(args[4], &derived, k * 6 * s->nbody, 1, "out_derived") == 0;
        if (ok && want_cfrc) ok = get_doubles(args[5], &cfrc, k * 6 * s->nbody, 1, "out_cfrc") == 0;
    }
    if (ok) {
        const double *a = actions.buf;
        Py_ssize_t nb3 = 3 * s->nbody;
        for (Py_ssize_t i = 0; i < k; i++) {
            s->set_state(s->m, s->d, (const double *)parent.buf + i * parent_stride, s->spec);
            memcpy(s->ctrl, a + i * s->nu, s->nu * sizeof(double));
            for (int f = 0; f < s->frame_skip; f++) s->step(s->m, s->d);
            if (physics_only) continue;
            if (want_cfrc) {
                s->rne_post_constraint(s->m, s->d);
                memcpy((double *)cfrc.buf + i * 6 * s->nbody, s->cfrc_ext,
                       6 * s->nbody * sizeof(double));
            }
            s->get_state(s->m, s->d, (double *)physics.buf + i * s->nphysics, s->spec);
            double *row = (double *)derived.buf + i * 6 * s->nbody;
            memcpy(row, s->xpos, nb3 * sizeof(double));
            memcpy(row + nb3, s->xipos, nb3 * sizeof(double));
        }
    }
    PyBuffer_Release(&parent);
    PyBuffer_Release(&actions);
    if (physics.obj) PyBuffer_Release(&physics);
    if (derived.obj) PyBuffer_Release(&derived);
    if (cfrc.obj) PyBuffer_Release(&cfrc);
    if (!ok) return NULL;
    return PyLong_FromSsize_t(k);
}

/* ------------------------------------------------------------------ the tree walk */

/* Node flags (search/native_tree.py keeps the same values). */
enum { TERMINATED = 1, TRUNCATED = 2, EXPANDED = 4 };

typedef struct {
    Py_ssize_t k, capacity;
    /* (capacity, K) edge statistics, row i = node i's children */
    double *q, *u, *n, *w, *c_prior, *rewards, *child_value;
    int64_t *child;   /* node id of each child, -1 until the search first selects it */
    int8_t *cflags;   /* each child's TERMINATED / TRUNCATED */
    /* (capacity,) per node */
    double *n_total, *value;
    int8_t *flags;
    double *bounds;   /* [q_min, q_max] over the whole tree */
    int64_t *counts;  /* [number of nodes] */
    int64_t *path_node, *path_k; /* (capacity,) the last descent */
} Tree;

static PyObject *make_tree(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* make_tree(K, capacity, q, u, n, w, c_prior, rewards, child_value, child, cflags,
     *           n_total, value, flags, bounds, counts, path_node, path_k): raw pointers into
     * arrays the Python tree owns and keeps alive; remade whenever it reallocates them. */
    if (nargs != 18) {
        PyErr_SetString(PyExc_TypeError, "make_tree takes 18 arguments");
        return NULL;
    }
    Tree *t = calloc(1, sizeof(Tree));
    if (!t) return PyErr_NoMemory();
    t->k = PyLong_AsSsize_t(args[0]);
    t->capacity = PyLong_AsSsize_t(args[1]);
    void **slots[] = {(void **)&t->q,       (void **)&t->u,           (void **)&t->n,
                      (void **)&t->w,       (void **)&t->c_prior,     (void **)&t->rewards,
                      (void **)&t->child_value, (void **)&t->child,   (void **)&t->cflags,
                      (void **)&t->n_total, (void **)&t->value,       (void **)&t->flags,
                      (void **)&t->bounds,  (void **)&t->counts,      (void **)&t->path_node,
                      (void **)&t->path_k};
    for (int i = 0; i < 16; i++) {
        *slots[i] = PyLong_AsVoidPtr(args[2 + i]);
        if (!*slots[i] && !PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "make_tree: a null array");
    }
    if (PyErr_Occurred()) {
        free(t);
        return NULL;
    }
    PyObject *capsule = PyCapsule_New(t, "polish_dist.tree", free_capsule);
    if (!capsule) free(t);
    return capsule;
}

/* MCTS._select: argmax of u * sqrt(log n(s)) + (q - lo) / (hi - lo), first index on ties. */
static Py_ssize_t select_child(const Tree *t, Py_ssize_t node, int per_node) {
    const double *q = t->q + node * t->k, *u = t->u + node * t->k;
    double lo, hi;
    if (per_node) {
        lo = hi = q[0];
        for (Py_ssize_t j = 1; j < t->k; j++) {
            if (q[j] < lo) lo = q[j];
            if (q[j] > hi) hi = q[j];
        }
    } else {
        lo = t->bounds[0];
        hi = t->bounds[1];
    }
    double scale = sqrt(log(t->n_total[node]));
    double span = hi - lo;
    double inv = span > 0 ? 1.0 / span : 0.0;
    Py_ssize_t best = 0;
    double best_score = 0.0;
    for (Py_ssize_t j = 0; j < t->k; j++) {
        /* coinciding bounds carry no information: the Q term is 0 (normalized_q) */
        double score = u[j] * scale + (span > 0 ? (q[j] - lo) * inv : 0.0);
        if (j == 0 || score > best_score) { best = j; best_score = score; }
    }
    return best;
}

/* descend(tree, root, per_node) -> (status, depth, node): walk down by UCT from the root,
 * recording the path, creating each selected child's node on first selection, until a
 * terminated child (status 0), a child at the time limit (1) or one not yet expanded (2,
 * the caller expands `node` and backs up its value). The caller guarantees room for one more
 * node. */
static PyObject *descend(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "descend takes 3 arguments");
        return NULL;
    }
    Tree *t = PyCapsule_GetPointer(args[0], "polish_dist.tree");
    if (!t) return NULL;
    Py_ssize_t node = PyLong_AsSsize_t(args[1]);
    int per_node = PyObject_IsTrue(args[2]);
    if (PyErr_Occurred()) return NULL;
    Py_ssize_t depth = 0;
    for (;;) {
        if (depth >= t->capacity) {
            PyErr_SetString(PyExc_RuntimeError, "descend: path longer than the tree");
            return NULL;
        }
        Py_ssize_t k = select_child(t, node, per_node);
        Py_ssize_t edge = node * t->k + k;
        t->path_node[depth] = node;
        t->path_k[depth] = k;
        depth++;
        int64_t child = t->child[edge];
        if (child < 0) {
            child = t->counts[0];
            if (child >= t->capacity) {
                PyErr_SetString(PyExc_RuntimeError, "descend: tree capacity exceeded");
                return NULL;
            }
            t->counts[0] = child + 1;
            t->child[edge] = child;
            t->value[child] = t->child_value[edge];
            t->flags[child] = t->cflags[edge];
            t->n_total[child] = 0.0;
        }
        int8_t f = t->flags[child];
        if (f & TERMINATED) return Py_BuildValue("(inn)", 0, depth, (Py_ssize_t)child);
        if (f & TRUNCATED) return Py_BuildValue("(inn)", 1, depth, (Py_ssize_t)child);
        if (!(f & EXPANDED)) return Py_BuildValue("(inn)", 2, depth, (Py_ssize_t)child);
        node = child;
    }
}

/* backup(tree, depth, value, reward_scale, discount): simulate's backup along the last path. */
static PyObject *backup(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "backup takes 5 arguments");
        return NULL;
    }
    Tree *t = PyCapsule_GetPointer(args[0], "polish_dist.tree");
    if (!t) return NULL;
    Py_ssize_t depth = PyLong_AsSsize_t(args[1]);
    double value = PyFloat_AsDouble(args[2]);
    double scale = PyFloat_AsDouble(args[3]);
    double gamma = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred()) return NULL;
    for (Py_ssize_t i = depth - 1; i >= 0; i--) {
        Py_ssize_t node = t->path_node[i], edge = node * t->k + t->path_k[i];
        value = t->rewards[edge] * scale + gamma * value;
        double n = t->n[edge] + 1.0;
        t->n[edge] = n;
        t->n_total[node] += 1.0;
        t->w[edge] += value;
        double q = t->w[edge] / n;
        t->q[edge] = q;
        t->u[edge] = t->c_prior[edge] / sqrt(n);
        if (q < t->bounds[0]) t->bounds[0] = q;
        if (q > t->bounds[1]) t->bounds[1] = q;
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"make_stepper", (PyCFunction)(void (*)(void))make_stepper, METH_FASTCALL,
     "A handle on one env's model and data for step_children."},
    {"step_children", (PyCFunction)(void (*)(void))step_children, METH_FASTCALL,
     "Step K actions from one parent state (the K-child expansion)."},
    {"make_tree", (PyCFunction)(void (*)(void))make_tree, METH_FASTCALL,
     "A handle on a search tree's arrays for descend and backup."},
    {"descend", (PyCFunction)(void (*)(void))descend, METH_FASTCALL,
     "Walk down the tree by UCT to the next leaf."},
    {"backup", (PyCFunction)(void (*)(void))backup, METH_FASTCALL,
     "Back a leaf's value up the last descent's path."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native",
                                    "The search's inner loops in C.", -1, methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }
