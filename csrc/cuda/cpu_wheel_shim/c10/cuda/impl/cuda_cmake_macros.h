// Stand-in for a header that torch generates only in its CUDA builds; lets the CUDA sources
// compile against torch's CPU wheel (compile check only, the result cannot run).
#pragma once
