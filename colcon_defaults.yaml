# Workspace defaults read by colcon (colcon-defaults) when run from the repository root.
# Command-line arguments override these.
list:
  base-paths: [src]
info:
  base-paths: [src]
graph:
  base-paths: [src]
build:
  base-paths: [src]
  build-base: build
  install-base: install
test:
  base-paths: [src]
  build-base: build
  install-base: install
test-result:
  test-result-base: build
