// The line protocol shared by the parity probes (geometry_io, confidence_io): each line of a
// file written by tests/test_cpp_parity.py is "KIND values...", answered by one output line.
#pragma once

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>

// Reads `path` line by line and calls `answer(kind, values)`, which prints the answer's
// fields and returns true, or returns false for a kind it does not know (the line is
// skipped). A line whose values do not parse ends the run: "bad line" on stderr, exit 2.
template <class Answer>
int run_line_probe(const char* path, Answer answer) {
  std::ifstream in(path);
  if (!in) {
    std::fprintf(stderr, "cannot open %s\n", path);
    return 2;
  }
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream values(line);
    std::string kind;
    values >> kind;
    if (!answer(kind, values)) continue;
    if (values.fail()) {
      std::fprintf(stderr, "bad line: %s\n", line.c_str());
      return 2;
    }
    std::printf("\n");
  }
  return 0;
}
