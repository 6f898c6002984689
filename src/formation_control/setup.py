"""Build script for the formation_control ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = "formation_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "tests", "tests.*"]),
    package_data={
        package_name: [
            "nodes/fastdds_profile.xml",
            "nodes/fastdds_profile_links.xml",
            "nodes/fastdds_profile_links_lockstep.xml",
        ]
    },
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
        # the node executables: small scripts that set the stop-signal handlers first
        ("lib/" + package_name, sorted(glob("bin/formation_*"))),
        # config/ is a symlink to the repository's top-level config/ directory.
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="formation_control maintainers",
    maintainer_email="maintainer@example.com",
    description="Distributed adaptive formation control of unicycle robots (ROS 2 Jazzy).",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "formation_sim = formation_control.tools.sim:main",
            "formation_analyze = formation_control.tools.analyze:main",
            "formation_bag_repair = formation_control.tools.bag_repair:main",
        ],
    },
)
