from glob import glob

from setuptools import find_packages, setup

package_name = "backlash_mpc"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["config/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("backlash_mpc/config/*.yaml")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "osqp", "daqp"],
    zip_safe=False,
    maintainer="backlash developers",
    maintainer_email="dev@backlash.invalid",
    description="Switched model predictive control (online QP and explicit) for a drive train with backlash.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["mpc_node = backlash_mpc.mpc_node:main"]},
)
