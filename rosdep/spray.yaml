# rosdep keys that the project's package.xml files use and rosdistro's rosdep/python.yaml does not define
# (tests/unit/test_package_manifests.py checks both). Register this file once as a rosdep source:
#   echo "yaml file://$PWD/rosdep/spray.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-spray.list
#   rosdep update
#   rosdep install --from-paths src --ignore-src -y --rosdistro jazzy
# The pip keys install the PyPI packages requirements.lock pins (their versions there).
python3-lz4:
  debian: [python3-lz4]
  ubuntu: [python3-lz4]
python3-zstandard:
  debian: [python3-zstandard]
  ubuntu: [python3-zstandard]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
python3-daqp-pip:
  debian:
    pip:
      packages: [daqp]
  ubuntu:
    pip:
      packages: [daqp]
