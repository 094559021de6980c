/* convex_nav._fastpath: min_distance's common case in C, calling the compiled kernel directly.
 *
 * convex_nav.distance.min_distance spends most of a single call outside the kernel: the Python checks of
 * the poses, the result's buffer, the result object, and the extension's argument adaptation (numba's
 * AOT wrapper wraps every array in a reference-counted MemInfo and releases it through the GIL). This
 * module does the same work for the common case -- two Shapes (their packed kernel rows), two native
 * float64 1-D ndarray poses (any strides), no warm start or a DistanceResult -- and calls
 * convex_nav._kernels.pair_distance through the C entry point numba generates beside its Python wrapper
 * in convex_nav._compiled (its "cfunc" wrapper, exported by convex_nav._build).
 *
 * That entry point takes each array as numba's array structure passed by value, which the x86-64 and
 * AArch64 calling conventions lower to its fields one after another (meminfo, parent, nitems, itemsize,
 * data, shape, strides): ARR(...) below passes them so, with no MemInfo (the kernel allocates nothing
 * and reference counting a NULL MemInfo does nothing). The build checks this call against the Python
 * path's bit for bit before it keeps this module (convex_nav._build), and the test suite again.
 *
 * fast_min_distance returns None for everything it does not handle (another pose type, an error code
 * of the kernel, a warm start other than None / a DistanceResult, anything unexpected): the caller then
 * takes the Python path, which gives the same result or raises the same ValueError as without this
 * module. It raises nothing for any such input, only MemoryError (and TypeError for another number of
 * arguments: it is private). An exception inside the kernel (which no valid input raises) is reported
 * through sys.unraisablehook by numba's C entry point, then raised by the Python path.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <stdint.h>

#define ARR_ARGS void *, void *, int64_t, int64_t, void *, int64_t, int64_t
#define ARR(data, n, stride) NULL, NULL, (int64_t)(n), (int64_t)8, (void *)(data), (int64_t)(n), (int64_t)(stride)

/* int64 pair_distance(ra, xa, rb, xb, wx, wy, buf) */
typedef int64_t (*pair_fn)(ARR_ARGS, ARR_ARGS, ARR_ARGS, ARR_ARGS, double, double, ARR_ARGS);

static pair_fn kernel = NULL;
static PyTypeObject *result_type = NULL;
static Py_ssize_t buf_offset = -1;  /* DistanceResult's _buf slot */
static npy_intp nbuf = 0;
static npy_intp o_u = 0, b_na = 0;  /* the direction's column and the first count's */
static PyObject *str_kernel = NULL;

/* a native float64 1-D ndarray (any strides), else NULL */
static PyArrayObject *
f8_vector(PyObject *x)
{
    if (!PyArray_CheckExact(x))
        return NULL;
    PyArrayObject *a = (PyArrayObject *)x;
    if (PyArray_NDIM(a) != 1 || PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISNOTSWAPPED(a))
        return NULL;
    return a;
}

/* the shape's packed row (shape.kernel_data[2]: a C-contiguous float64 vector), a new reference, else NULL
 * (a Shape caches the tuple, but a getter may make a new one per access: the row is held until the call
 * has returned) */
static PyArrayObject *
shape_row(PyObject *shape)
{
    PyObject *k = PyObject_GetAttr(shape, str_kernel);
    if (k == NULL) {
        PyErr_Clear();
        return NULL;
    }
    PyArrayObject *row = NULL;
    if (PyTuple_CheckExact(k) && PyTuple_GET_SIZE(k) >= 3) {
        row = f8_vector(PyTuple_GET_ITEM(k, 2));
        if (row != NULL && !PyArray_IS_C_CONTIGUOUS(row))
            row = NULL;
        Py_XINCREF(row);
    }
    Py_DECREF(k);
    return row;
}

static PyObject *
fast_min_distance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "fast_min_distance(shape_a, pose_a, shape_b, pose_b, warm_start)");
        return NULL;
    }
    if (kernel == NULL)
        Py_RETURN_NONE;
    PyObject *r = Py_None;  /* the answer: None (not handled here), NULL (MemoryError) or the result */
    PyArrayObject *buf = NULL;
    PyArrayObject *ra = shape_row(args[0]);
    PyArrayObject *rb = ra == NULL ? NULL : shape_row(args[2]);
    /* the poses and the warm start are the caller's arguments (alive for the call); only their numbers are
     * read, after the getters above and before anything else runs Python code */
    PyArrayObject *xa = f8_vector(args[1]), *xb = f8_vector(args[3]);
    if (rb == NULL || xa == NULL || xb == NULL)
        goto done;
    double wx = 0.0, wy = 0.0;
    PyObject *warm = args[4];
    if (warm != Py_None) {
        if (Py_TYPE(warm) != result_type)
            goto done;
        PyObject *wb = *(PyObject **)((char *)warm + buf_offset);
        PyArrayObject *w = wb == NULL ? NULL : f8_vector(wb);
        if (w == NULL || PyArray_DIM(w, 0) < o_u + 2)
            goto done;
        const char *p = PyArray_BYTES(w);
        npy_intp s = PyArray_STRIDE(w, 0);
        wx = *(const double *)(p + o_u * s);
        wy = *(const double *)(p + (o_u + 1) * s);
    }
    buf = (PyArrayObject *)PyArray_SimpleNew(1, &nbuf, NPY_DOUBLE);
    if (buf == NULL) {
        r = NULL;
        goto done;
    }
    double *b = (double *)PyArray_DATA(buf);
    /* the kernel writes the count last: still -1 means it stopped early (an exception inside the kernel,
     * which numba's C entry point reports through sys.unraisablehook and returns 0 for): the Python path
     * then computes again and raises it */
    b[b_na] = -1.0;
    int64_t code = kernel(ARR(PyArray_DATA(ra), PyArray_DIM(ra, 0), 8),
                          ARR(PyArray_DATA(xa), PyArray_DIM(xa, 0), PyArray_STRIDE(xa, 0)),
                          ARR(PyArray_DATA(rb), PyArray_DIM(rb, 0), 8),
                          ARR(PyArray_DATA(xb), PyArray_DIM(xb, 0), PyArray_STRIDE(xb, 0)),
                          wx, wy, ARR(b, nbuf, 8));
    if (code != 0 || !(b[b_na] >= 0.0))
        goto done;
    r = result_type->tp_alloc(result_type, 0);
    if (r != NULL) {
        *(PyObject **)((char *)r + buf_offset) = (PyObject *)buf;  /* the reference moves into the slot */
        buf = NULL;
    }
done:
    Py_XDECREF(buf);
    Py_XDECREF(ra);
    Py_XDECREF(rb);
    if (r == Py_None)
        Py_RETURN_NONE;
    return r;
}

/* setup(address, result_type, nbuf, o_u, b_na): the kernel's C entry point, DistanceResult and the
 * layout of its buffer (convex_nav._kernels.NBUF, O_U, B_NA) */
static PyObject *
setup(PyObject *self, PyObject *args)
{
    unsigned long long address;
    PyObject *type;
    Py_ssize_t n, u, na;
    if (!PyArg_ParseTuple(args, "KO!nnn", &address, &PyType_Type, &type, &n, &u, &na))
        return NULL;
    if (address == 0 || n <= 0 || u < 0 || na < 0 || u + 2 > n || na >= n) {
        PyErr_SetString(PyExc_ValueError, "setup: bad address or buffer layout");
        return NULL;
    }
    PyObject *d = PyObject_GetAttrString(type, "_buf");
    if (d == NULL)
        return NULL;
    if (!Py_IS_TYPE(d, &PyMemberDescr_Type) || ((PyMemberDescrObject *)d)->d_member->type != T_OBJECT_EX
        || PyDescr_TYPE(d) != (PyTypeObject *)type) {
        Py_DECREF(d);
        PyErr_SetString(PyExc_TypeError, "setup: result_type._buf is not a __slots__ member");
        return NULL;
    }
    buf_offset = ((PyMemberDescrObject *)d)->d_member->offset;
    Py_DECREF(d);
    Py_XSETREF(result_type, (PyTypeObject *)Py_NewRef(type));
    nbuf = (npy_intp)n;
    o_u = (npy_intp)u;
    b_na = (npy_intp)na;
    kernel = (pair_fn)(uintptr_t)address;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"fast_min_distance", (PyCFunction)(void (*)(void))fast_min_distance, METH_FASTCALL,
     "fast_min_distance(shape_a, pose_a, shape_b, pose_b, warm_start) -> DistanceResult or None (see the "
     "module's comment)"},
    {"setup", setup, METH_VARARGS, "setup(address, result_type, nbuf, o_u, b_na)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastpath", NULL, -1, methods};

PyMODINIT_FUNC
PyInit__fastpath(void)
{
    import_array();
    str_kernel = PyUnicode_InternFromString("kernel_data");
    if (str_kernel == NULL)
        return NULL;
    return PyModule_Create(&module);
}
