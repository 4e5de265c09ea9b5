/* The bus's own fixed payload layouts, encoded and decoded in C.
 *
 * stack/bus/messages.py describes each layout (a template payload, its constant byte runs, the
 * doubles with their accepted ranges) and keeps the Python implementation, which this module
 * mirrors byte for byte and value for value (tests/test_bus_fastpath.py). A payload or a value
 * outside the layout goes to the Python fallback the layout was given, so the C code has one
 * job: the common case, with as few instructions as possible, because every sample on the
 * control path is decoded on a cold cache (see bench/bus.py).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#define MAX_RUNS 8
#define MAX_VALUES 16
#define ARM 6
#define MAX_SEC_F 2147483647.0
#define NANOS 1000000000LL

static PyObject *empty_tuple;
static PyObject *s_positions, *s_velocities, *s_gripper, *s_stamp, *s_names, *s_data, *s_frame_id;

/* JointLayout ---------------------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    PyObject *template;       /* bytes: a whole payload; its constant runs are the layout's */
    Py_ssize_t size;
    int runs;
    Py_ssize_t run_at[MAX_RUNS], run_len[MAX_RUNS];
    int values;
    Py_ssize_t value_at[MAX_VALUES];
    double low[MAX_VALUES], high[MAX_VALUES];
    Py_ssize_t positions_at;  /* 6 arm positions, then the 2 finger positions */
    Py_ssize_t velocities_at; /* 6 arm velocities, then 2 finger velocities; 0: none */
    double finger_travel;
    PyTypeObject *value_type;
    PyObject *names;          /* stored as the value's `names`, or None for no such field */
    PyObject *decode_fallback, *encode_fallback;
} JointLayout;

static int
joint_traverse(JointLayout *self, visitproc visit, void *arg)
{
    Py_VISIT(self->template);
    Py_VISIT(self->value_type);
    Py_VISIT(self->names);
    Py_VISIT(self->decode_fallback);
    Py_VISIT(self->encode_fallback);
    return 0;
}

static int
joint_clear(JointLayout *self)
{
    Py_CLEAR(self->template);
    Py_CLEAR(self->value_type);
    Py_CLEAR(self->names);
    Py_CLEAR(self->decode_fallback);
    Py_CLEAR(self->encode_fallback);
    return 0;
}

static void
joint_dealloc(JointLayout *self)
{
    PyObject_GC_UnTrack(self);
    joint_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int
check_span(Py_ssize_t at, Py_ssize_t len, Py_ssize_t size)
{
    /* 0 when bytes at .. at + len lie within a payload of `size` bytes. */
    if (at < 0 || len <= 0 || at > size - len) {
        PyErr_Format(PyExc_ValueError, "span (%zd, %zd) outside a %zd-byte payload", at, len, size);
        return -1;
    }
    return 0;
}

static int
read_span(PyObject *item, Py_ssize_t size, Py_ssize_t width, Py_ssize_t *at, Py_ssize_t *len)
{
    /* An (offset, length) tuple, or (offset, ...) of `width` bytes when width > 0, within the payload. */
    if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) < (width > 0 ? 1 : 2)) {
        PyErr_SetString(PyExc_TypeError, width > 0 ? "expected (offset, ...)" : "expected (offset, length)");
        return -1;
    }
    *at = PyLong_AsSsize_t(PyTuple_GET_ITEM(item, 0));
    *len = width > 0 ? width : PyLong_AsSsize_t(PyTuple_GET_ITEM(item, 1));
    if (PyErr_Occurred())
        return -1;
    return check_span(*at, *len, size);
}

static int
joint_init(JointLayout *self, PyObject *args, PyObject *kwargs)
{
    static char *keywords[] = {"template", "runs", "values", "positions_at", "velocities_at", "finger_travel",
                               "value_type", "names", "decode_fallback", "encode_fallback", NULL};
    PyObject *template, *runs, *values, *value_type, *names, *decode_fallback, *encode_fallback;
    Py_ssize_t positions_at, velocities_at, len;
    double finger_travel;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "SO!O!nndO!OOO", keywords, &template, &PyTuple_Type, &runs,
                                     &PyTuple_Type, &values, &positions_at, &velocities_at, &finger_travel,
                                     &PyType_Type, &value_type, &names, &decode_fallback, &encode_fallback))
        return -1;
    if (!PyCallable_Check(decode_fallback) || !PyCallable_Check(encode_fallback)) {
        PyErr_SetString(PyExc_TypeError, "the fallbacks must be callable");
        return -1;
    }
    /* Unusable (decode and encode refuse) until every argument has passed, also on a second call. */
    joint_clear(self);
    Py_ssize_t size = PyBytes_GET_SIZE(template);
    if (size < 12) {
        PyErr_SetString(PyExc_ValueError, "a payload with a header has at least 12 bytes");
        return -1;
    }
    if (PyTuple_GET_SIZE(runs) > MAX_RUNS || PyTuple_GET_SIZE(values) > MAX_VALUES) {
        PyErr_Format(PyExc_ValueError, "at most %d constant runs and %d values", MAX_RUNS, MAX_VALUES);
        return -1;
    }
    self->runs = (int)PyTuple_GET_SIZE(runs);
    for (int i = 0; i < self->runs; i++)
        if (read_span(PyTuple_GET_ITEM(runs, i), size, 0, &self->run_at[i], &self->run_len[i]) < 0)
            return -1;
    self->values = (int)PyTuple_GET_SIZE(values);
    for (int i = 0; i < self->values; i++) {
        PyObject *item = PyTuple_GET_ITEM(values, i);
        if (read_span(item, size, 8, &self->value_at[i], &len) < 0)
            return -1;
        if (PyTuple_GET_SIZE(item) != 3) {
            PyErr_SetString(PyExc_TypeError, "a value is (offset, lowest, highest)");
            return -1;
        }
        self->low[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(item, 1));
        self->high[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(item, 2));
        if (PyErr_Occurred())
            return -1;
    }
    if (check_span(positions_at, 8 * (ARM + 2), size) < 0 ||
        (velocities_at && check_span(velocities_at, 8 * (ARM + 2), size) < 0))
        return -1;
    self->positions_at = positions_at;
    self->velocities_at = velocities_at;
    self->size = size;
    self->finger_travel = finger_travel;
    self->template = Py_NewRef(template);
    self->value_type = (PyTypeObject *)Py_NewRef(value_type);
    self->names = Py_NewRef(names);
    self->decode_fallback = Py_NewRef(decode_fallback);
    self->encode_fallback = Py_NewRef(encode_fallback);
    return 0;
}

static PyObject *
view_of(PyObject *payload, PyArray_Descr *descr, int ndim, npy_intp *dims, Py_ssize_t at)
{
    /* A read-only view of the payload's bytes from `at` (stealing descr), as np.frombuffer makes. */
    PyObject *array = PyArray_NewFromDescr(&PyArray_Type, descr, ndim, dims, NULL,
                                           (void *)(PyBytes_AS_STRING(payload) + at), 0, NULL);
    if (array == NULL)
        return NULL;
    Py_INCREF(payload);
    if (PyArray_SetBaseObject((PyArrayObject *)array, payload) < 0) {
        Py_DECREF(array);
        return NULL;
    }
    return array;
}

static PyObject *
arm_view(PyObject *payload, Py_ssize_t at)
{
    /* The (6,) float64 view of an arm vector. */
    npy_intp dims[1] = {ARM};
    PyArray_Descr *descr = PyArray_DescrFromType(NPY_FLOAT64);
    return descr == NULL ? NULL : view_of(payload, descr, 1, dims, at);
}

static int
set_new(PyObject *dict, PyObject *key, PyObject *value)
{
    /* dict[key] = value, stealing value. */
    if (value == NULL)
        return -1;
    int result = PyDict_SetItem(dict, key, value);
    Py_DECREF(value);
    return result;
}

static PyObject *
new_value(PyTypeObject *type, PyObject **dict)
{
    /* object.__new__(type) and its __dict__, as the Python fast paths fill values in. */
    PyObject *value = PyBaseObject_Type.tp_new(type, empty_tuple, NULL);
    if (value == NULL)
        return NULL;
    *dict = PyObject_GenericGetDict(value, NULL);
    if (*dict == NULL) {
        Py_DECREF(value);
        return NULL;
    }
    return value;
}

static int
ready(void *field)
{
    /* Whether __init__ ran: a bare __new__ leaves every reference NULL. */
    if (field == NULL)
        PyErr_SetString(PyExc_RuntimeError, "layout not initialised: call the type with its arguments");
    return field != NULL;
}

static PyObject *
joint_decode(JointLayout *self, PyObject *payload)
{
    if (!ready(self->template))
        return NULL;
    if (!PyBytes_CheckExact(payload) || PyBytes_GET_SIZE(payload) != self->size)
        return PyObject_CallOneArg(self->decode_fallback, payload);
    const char *bytes = PyBytes_AS_STRING(payload);
    const char *template = PyBytes_AS_STRING(self->template);
    for (int i = 0; i < self->runs; i++)
        if (memcmp(bytes + self->run_at[i], template + self->run_at[i], self->run_len[i]) != 0)
            return PyObject_CallOneArg(self->decode_fallback, payload);
    int32_t sec;
    uint32_t nanosec;
    memcpy(&sec, bytes + 4, 4);
    memcpy(&nanosec, bytes + 8, 4);
    if (sec < 0 || nanosec >= NANOS)
        return PyObject_CallOneArg(self->decode_fallback, payload);
    for (int i = 0; i < self->values; i++) {
        double value;
        memcpy(&value, bytes + self->value_at[i], 8);
        if (!(self->low[i] <= value && value <= self->high[i])) /* NaN fails both */
            return PyObject_CallOneArg(self->decode_fallback, payload);
    }
    double left, right;
    memcpy(&left, bytes + self->positions_at + 8 * ARM, 8);
    memcpy(&right, bytes + self->positions_at + 8 * (ARM + 1), 8);
    double gripper = (left + right) / 2.0 / self->finger_travel;
    gripper = gripper < 0.0 ? 0.0 : gripper > 1.0 ? 1.0 : gripper;
    /* (sec * 10**9 + nanosec) / 1e9 as Python computes it: the exact integer rounded to a double. */
    double stamp = (double)((int64_t)sec * NANOS + (int64_t)nanosec) / 1e9;

    PyObject *dict;
    PyObject *value = new_value(self->value_type, &dict);
    if (value == NULL)
        return NULL;
    if (set_new(dict, s_positions, arm_view(payload, self->positions_at)) < 0 ||
        (self->velocities_at && set_new(dict, s_velocities, arm_view(payload, self->velocities_at)) < 0) ||
        set_new(dict, s_gripper, PyFloat_FromDouble(gripper)) < 0 ||
        set_new(dict, s_stamp, PyFloat_FromDouble(stamp)) < 0 ||
        (self->names != Py_None && PyDict_SetItem(dict, s_names, self->names) < 0)) {
        Py_DECREF(dict);
        Py_DECREF(value);
        return NULL;
    }
    Py_DECREF(dict);
    return value;
}

static int
arm_vector(PyObject *object, char *out)
{
    /* Copy a little-endian float64 (6,) ndarray's values to out; 0 for anything else. */
    if (!PyArray_CheckExact(object))
        return 0;
    PyArrayObject *array = (PyArrayObject *)object;
    if (PyArray_NDIM(array) != 1 || PyArray_DIM(array, 0) != ARM || PyArray_TYPE(array) != NPY_FLOAT64 ||
        !PyArray_ISNOTSWAPPED(array))
        return 0;
    const char *data = PyArray_BYTES(array);
    npy_intp stride = PyArray_STRIDE(array, 0);
    for (int i = 0; i < ARM; i++)
        memcpy(out + 8 * i, data + i * stride, 8);
    return 1;
}

static int
payload_start(PyObject *stamp_object, char *out)
{
    /* Write (sec, nanosec) of a float stamp in 0 .. 2**31 s; 0 for anything else. */
    if (!PyFloat_CheckExact(stamp_object))
        return 0;
    double stamp = PyFloat_AS_DOUBLE(stamp_object);
    if (!(0.0 <= stamp && stamp < MAX_SEC_F))
        return 0;
    /* round(stamp * 1e9): to the nearest integer, ties to even, as Python's round. */
    int64_t nanoseconds = (int64_t)nearbyint(stamp * 1e9);
    int32_t sec = (int32_t)(nanoseconds / NANOS);
    uint32_t nanosec = (uint32_t)(nanoseconds % NANOS);
    memcpy(out + 4, &sec, 4);
    memcpy(out + 8, &nanosec, 4);
    return 1;
}

static PyObject *
joint_encode(JointLayout *self, PyObject *value)
{
    if (!ready(self->template))
        return NULL;
    char arm[8 * ARM], velocities[8 * ARM], start[12];
    PyObject *stamp = NULL, *positions = NULL, *velocity = NULL, *gripper = NULL, *result = NULL;
    int fast = (stamp = PyObject_GetAttr(value, s_stamp)) != NULL && payload_start(stamp, start) &&
               (gripper = PyObject_GetAttr(value, s_gripper)) != NULL && PyFloat_CheckExact(gripper) &&
               (positions = PyObject_GetAttr(value, s_positions)) != NULL && arm_vector(positions, arm) &&
               (!self->velocities_at ||
                ((velocity = PyObject_GetAttr(value, s_velocities)) != NULL && arm_vector(velocity, velocities)));
    if (fast) {
        double finger = PyFloat_AS_DOUBLE(gripper) * self->finger_travel;
        result = PyBytes_FromStringAndSize(PyBytes_AS_STRING(self->template), self->size);
        if (result != NULL) {
            char *bytes = PyBytes_AS_STRING(result);
            memcpy(bytes + 4, start + 4, 8);
            memcpy(bytes + self->positions_at, arm, sizeof arm);
            memcpy(bytes + self->positions_at + 8 * ARM, &finger, 8);
            memcpy(bytes + self->positions_at + 8 * (ARM + 1), &finger, 8);
            if (self->velocities_at) /* the fingers' two velocities stay the template's 0.0 */
                memcpy(bytes + self->velocities_at, velocities, sizeof velocities);
        }
    } else {
        PyErr_Clear(); /* a missing attribute: the fallback names the problem */
        result = PyObject_CallOneArg(self->encode_fallback, value);
    }
    Py_XDECREF(stamp);
    Py_XDECREF(gripper);
    Py_XDECREF(positions);
    Py_XDECREF(velocity);
    return result;
}

static PyMethodDef joint_methods[] = {
    {"decode", (PyCFunction)joint_decode, METH_O, "The value of a payload (the fallback's for another layout)."},
    {"encode", (PyCFunction)joint_encode, METH_O, "The payload of a value (the fallback's for another kind)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject JointLayoutType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "stack.bus._fastpath.JointLayout",
    .tp_doc = "A JointState payload layout of the bus, decoded and encoded in C.",
    .tp_basicsize = sizeof(JointLayout),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)joint_init,
    .tp_dealloc = (destructor)joint_dealloc,
    .tp_traverse = (traverseproc)joint_traverse,
    .tp_clear = (inquiry)joint_clear,
    .tp_methods = joint_methods,
};

/* ImageLayouts --------------------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    PyObject *layouts;        /* dict: payload size -> (head, offset, dtype, shape, frame_id, depth) */
    PyTypeObject *value_type;
    PyObject *head_of;        /* head_of(frame_id, shape, dtype) -> the bytes between stamp and pixels */
    PyObject *decode_fallback, *encode_fallback;
    /* The head of the last frame encoded, and what it was made for. */
    PyObject *last_head, *last_frame_id;
    int last_type, last_ndim;
    npy_intp last_dims[NPY_MAXDIMS];
} ImageLayouts;

static int
image_traverse(ImageLayouts *self, visitproc visit, void *arg)
{
    Py_VISIT(self->layouts);
    Py_VISIT(self->value_type);
    Py_VISIT(self->head_of);
    Py_VISIT(self->decode_fallback);
    Py_VISIT(self->encode_fallback);
    Py_VISIT(self->last_head);
    Py_VISIT(self->last_frame_id);
    return 0;
}

static int
image_clear(ImageLayouts *self)
{
    Py_CLEAR(self->layouts);
    Py_CLEAR(self->value_type);
    Py_CLEAR(self->head_of);
    Py_CLEAR(self->decode_fallback);
    Py_CLEAR(self->encode_fallback);
    Py_CLEAR(self->last_head);
    Py_CLEAR(self->last_frame_id);
    return 0;
}

static void
image_dealloc(ImageLayouts *self)
{
    PyObject_GC_UnTrack(self);
    image_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int
image_init(ImageLayouts *self, PyObject *args, PyObject *kwargs)
{
    static char *keywords[] = {"layouts", "value_type", "head_of", "decode_fallback", "encode_fallback", NULL};
    PyObject *layouts, *value_type, *head_of, *decode_fallback, *encode_fallback;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "O!O!OOO", keywords, &PyDict_Type, &layouts, &PyType_Type,
                                     &value_type, &head_of, &decode_fallback, &encode_fallback))
        return -1;
    if (!PyCallable_Check(head_of) || !PyCallable_Check(decode_fallback) || !PyCallable_Check(encode_fallback)) {
        PyErr_SetString(PyExc_TypeError, "head_of and the fallbacks must be callable");
        return -1;
    }
    Py_INCREF(layouts);
    Py_XSETREF(self->layouts, layouts);
    Py_INCREF(value_type);
    Py_XSETREF(self->value_type, (PyTypeObject *)value_type);
    Py_INCREF(head_of);
    Py_XSETREF(self->head_of, head_of);
    Py_INCREF(decode_fallback);
    Py_XSETREF(self->decode_fallback, decode_fallback);
    Py_INCREF(encode_fallback);
    Py_XSETREF(self->encode_fallback, encode_fallback);
    Py_CLEAR(self->last_head);
    Py_CLEAR(self->last_frame_id);
    return 0;
}

static PyObject *
image_frame(ImageLayouts *self, PyObject *payload, PyObject *layout)
{
    /* The frame of a payload of the size of `layout` (owned by the caller), or NULL with no
     * error set when the payload does not match it. */
    if (!PyTuple_Check(layout) || PyTuple_GET_SIZE(layout) != 6)
        return NULL;
    PyObject *head = PyTuple_GET_ITEM(layout, 0), *offset_object = PyTuple_GET_ITEM(layout, 1);
    PyObject *dtype = PyTuple_GET_ITEM(layout, 2), *shape = PyTuple_GET_ITEM(layout, 3);
    PyObject *frame_id = PyTuple_GET_ITEM(layout, 4), *depth = PyTuple_GET_ITEM(layout, 5);
    if (depth != Py_False || !PyBytes_CheckExact(head) || !PyLong_CheckExact(offset_object) ||
        !PyArray_DescrCheck(dtype) || !PyTuple_Check(shape) || PyTuple_GET_SIZE(shape) > NPY_MAXDIMS)
        return NULL;
    const char *bytes = PyBytes_AS_STRING(payload);
    Py_ssize_t size = PyBytes_GET_SIZE(payload), head_len = PyBytes_GET_SIZE(head);
    if (12 + head_len > size || memcmp(bytes + 12, PyBytes_AS_STRING(head), head_len) != 0)
        return NULL;
    int32_t sec;
    uint32_t nanosec;
    memcpy(&sec, bytes + 4, 4);
    memcpy(&nanosec, bytes + 8, 4);
    if (memcmp(bytes, "\x00\x01\x00\x00", 4) != 0 || sec < 0 || nanosec >= NANOS)
        return NULL;
    Py_ssize_t offset = PyLong_AsSsize_t(offset_object);
    int ndim = (int)PyTuple_GET_SIZE(shape);
    npy_intp dims[NPY_MAXDIMS];
    Py_ssize_t count = PyDataType_ELSIZE((PyArray_Descr *)dtype);
    int fits = 1;
    for (int i = 0; i < ndim && fits; i++) {
        dims[i] = PyLong_AsSsize_t(PyTuple_GET_ITEM(shape, i));
        fits = dims[i] >= 0 && (dims[i] == 0 || count <= size / dims[i]); /* count * dims[i] <= size */
        count *= fits ? dims[i] : 0;
    }
    if (PyErr_Occurred()) {
        PyErr_Clear();
        return NULL;
    }
    /* Never read outside the payload, whatever the layout says. */
    if (!fits || offset < 12 + head_len || offset > size - count)
        return NULL;
    double stamp = (double)((int64_t)sec * NANOS + (int64_t)nanosec) / 1e9;

    Py_INCREF(dtype); /* stolen by view_of */
    PyObject *pixels = view_of(payload, (PyArray_Descr *)dtype, ndim, dims, offset);
    if (pixels == NULL)
        return NULL;
    PyObject *dict;
    PyObject *value = new_value(self->value_type, &dict);
    if (value == NULL) {
        Py_DECREF(pixels);
        return NULL;
    }
    if (set_new(dict, s_data, pixels) < 0 || set_new(dict, s_stamp, PyFloat_FromDouble(stamp)) < 0 ||
        PyDict_SetItem(dict, s_frame_id, frame_id) < 0) {
        Py_DECREF(dict);
        Py_DECREF(value);
        return NULL;
    }
    Py_DECREF(dict);
    return value;
}

static PyObject *
image_decode(ImageLayouts *self, PyObject *payload)
{
    /* A frame like the last fully checked one of its size (its layout, recorded by the Python
     * reader) is read after one comparison; anything else, depth included, goes to the fallback. */
    if (!ready(self->layouts))
        return NULL;
    if (!PyBytes_CheckExact(payload))
        return PyObject_CallOneArg(self->decode_fallback, payload);
    PyObject *key = PyLong_FromSsize_t(PyBytes_GET_SIZE(payload));
    if (key == NULL)
        return NULL;
    PyObject *layout = PyDict_GetItemWithError(self->layouts, key);
    Py_DECREF(key);
    if (layout == NULL && PyErr_Occurred())
        return NULL;
    PyObject *frame = NULL;
    if (layout != NULL) {
        Py_INCREF(layout); /* the dict may change while the frame is made */
        frame = image_frame(self, payload, layout);
        Py_DECREF(layout);
        if (frame == NULL && PyErr_Occurred())
            return NULL;
    }
    return frame != NULL ? frame : PyObject_CallOneArg(self->decode_fallback, payload);
}

static PyObject *
image_head(ImageLayouts *self, PyObject *frame_id, PyArrayObject *data)
{
    /* The head for these pixels and frame id (a new reference): the last one's, or head_of's. */
    int ndim = PyArray_NDIM(data);
    npy_intp *dims = PyArray_DIMS(data);
    if (self->last_head != NULL && self->last_type == PyArray_TYPE(data) && self->last_ndim == ndim &&
        memcmp(self->last_dims, dims, ndim * sizeof(npy_intp)) == 0 &&
        (self->last_frame_id == frame_id || PyUnicode_Compare(self->last_frame_id, frame_id) == 0))
        return Py_NewRef(self->last_head);
    PyObject *shape = PyObject_GetAttrString((PyObject *)data, "shape");
    if (shape == NULL)
        return NULL;
    PyObject *head = PyObject_CallFunctionObjArgs(self->head_of, frame_id, shape, PyArray_DESCR(data), NULL);
    Py_DECREF(shape);
    if (head == NULL)
        return NULL;
    if (!PyBytes_CheckExact(head)) {
        Py_DECREF(head);
        PyErr_SetString(PyExc_TypeError, "head_of must return bytes");
        return NULL;
    }
    Py_XSETREF(self->last_head, Py_NewRef(head));
    Py_INCREF(frame_id);
    Py_XSETREF(self->last_frame_id, frame_id);
    self->last_type = PyArray_TYPE(data);
    self->last_ndim = ndim;
    memcpy(self->last_dims, dims, ndim * sizeof(npy_intp));
    return head;
}

static PyObject *
image_encode(ImageLayouts *self, PyObject *value)
{
    if (!ready(self->layouts))
        return NULL;
    char start[12];
    PyObject *stamp = NULL, *data = NULL, *frame_id = NULL, *result = NULL;
    int fast = (stamp = PyObject_GetAttr(value, s_stamp)) != NULL && payload_start(stamp, start) &&
               (data = PyObject_GetAttr(value, s_data)) != NULL && PyArray_CheckExact(data) &&
               PyArray_IS_C_CONTIGUOUS((PyArrayObject *)data) && PyArray_ISNOTSWAPPED((PyArrayObject *)data) &&
               (frame_id = PyObject_GetAttr(value, s_frame_id)) != NULL && PyUnicode_CheckExact(frame_id);
    if (fast) {
        PyObject *head = image_head(self, frame_id, (PyArrayObject *)data);
        if (head != NULL) {
            Py_ssize_t head_len = PyBytes_GET_SIZE(head), count = PyArray_NBYTES((PyArrayObject *)data);
            result = PyBytes_FromStringAndSize(NULL, 12 + head_len + count);
            if (result != NULL) {
                char *bytes = PyBytes_AS_STRING(result);
                memcpy(bytes, "\x00\x01\x00\x00", 4);
                memcpy(bytes + 4, start + 4, 8);
                memcpy(bytes + 12, PyBytes_AS_STRING(head), head_len);
                memcpy(bytes + 12 + head_len, PyArray_BYTES((PyArrayObject *)data), count);
            }
            Py_DECREF(head);
        }
    } else {
        PyErr_Clear(); /* a missing attribute: the fallback names the problem */
        result = PyObject_CallOneArg(self->encode_fallback, value);
    }
    Py_XDECREF(stamp);
    Py_XDECREF(data);
    Py_XDECREF(frame_id);
    return result;
}

static PyMethodDef image_methods[] = {
    {"decode", (PyCFunction)image_decode, METH_O, "The frame of a payload (the fallback's for an unknown layout)."},
    {"encode", (PyCFunction)image_encode, METH_O, "The payload of a frame (the fallback's for other pixels)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ImageLayoutsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "stack.bus._fastpath.ImageLayouts",
    .tp_doc = "The Image payload layouts checked so far, decoded and encoded in C.",
    .tp_basicsize = sizeof(ImageLayouts),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)image_init,
    .tp_dealloc = (destructor)image_dealloc,
    .tp_traverse = (traverseproc)image_traverse,
    .tp_clear = (inquiry)image_clear,
    .tp_methods = image_methods,
};

/* Module --------------------------------------------------------------------------------- */

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "stack.bus._fastpath",
    .m_doc = "The bus's own fixed payload layouts, encoded and decoded in C.",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__fastpath(void)
{
#if PY_BIG_ENDIAN
    /* The payloads are little endian and read here with plain copies: leave them to Python. */
    PyErr_SetString(PyExc_ImportError, "stack.bus._fastpath reads little-endian payloads on little-endian hosts only");
    return NULL;
#endif
    import_array();
    if (PyType_Ready(&JointLayoutType) < 0 || PyType_Ready(&ImageLayoutsType) < 0)
        return NULL;
    empty_tuple = PyTuple_New(0);
    s_positions = PyUnicode_InternFromString("positions");
    s_velocities = PyUnicode_InternFromString("velocities");
    s_gripper = PyUnicode_InternFromString("gripper");
    s_stamp = PyUnicode_InternFromString("stamp");
    s_names = PyUnicode_InternFromString("names");
    s_data = PyUnicode_InternFromString("data");
    s_frame_id = PyUnicode_InternFromString("frame_id");
    if (!empty_tuple || !s_positions || !s_velocities || !s_gripper || !s_stamp || !s_names || !s_data || !s_frame_id)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddObjectRef(m, "JointLayout", (PyObject *)&JointLayoutType) < 0 ||
        PyModule_AddObjectRef(m, "ImageLayouts", (PyObject *)&ImageLayoutsType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
