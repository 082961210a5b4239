// Lets `import polarstream._C` load the shared library; the ops register themselves through
// TORCH_LIBRARY when it loads. Only the Python build compiles this file.
#include <Python.h>

extern "C" {
PyObject* PyInit__C(void) {
  static struct PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
  return PyModule_Create(&module_def);
}
}
