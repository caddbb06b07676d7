from setuptools import find_packages, setup

package_name = "backlash_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml"],
    zip_safe=True,
    maintainer="backlash developers",
    maintainer_email="dev@backlash.invalid",
    description="Exact simulation of a drive train with an elastic shaft and gear backlash.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["plant_node = backlash_plant.plant_node:main"]},
)
