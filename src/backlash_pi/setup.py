from setuptools import find_packages, setup

package_name = "backlash_pi"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy"],
    zip_safe=True,
    maintainer="backlash developers",
    maintainer_email="dev@backlash.invalid",
    description="Discrete PI speed controller with saturation and anti-windup (the paper's baseline).",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["pi_node = backlash_pi.pi_node:main"]},
)
