# One named float64 array (row-major), the building block of Policy and GPModel.
string name
uint32[] shape
float64[] data
