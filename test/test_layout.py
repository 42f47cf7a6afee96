"""The installed workspace: what `ros2 run` and `ros2 launch` need on a real Jazzy install."""

import ast
import importlib.util
import os
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ('pms_sim', 'pms_driver', 'pms_controllers', 'pms_ident')
PREFIX = Path(os.environ['AMENT_PREFIX_PATH'].split(os.pathsep)[0])


def console_scripts(package):
    """Return (executable, module, function) of each console script in the package's setup.py."""
    tree = ast.parse((REPO / 'src' / package / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    for item in value.elts:
                        name, target = (part.strip() for part in item.value.split('='))
                        module, function = target.split(':')
                        yield name, module, function


@pytest.mark.parametrize('package', PACKAGES)
def test_package_is_a_complete_ament_python_package(package):
    root = REPO / 'src' / package
    manifest = ElementTree.parse(root / 'package.xml').getroot()
    assert manifest.get('format') == '3'
    assert manifest.findtext('name') == package
    assert manifest.find('export/build_type').text == 'ament_python'
    assert (root / 'resource' / package).is_file()
    setup_cfg = (root / 'setup.cfg').read_text()
    assert f'script_dir=$base/lib/{package}' in setup_cfg
    assert f'install_scripts=$base/lib/{package}' in setup_cfg


@pytest.mark.parametrize('package', PACKAGES)
def test_installed_layout_is_what_ros2_run_expects(package):
    assert (PREFIX / 'share/ament_index/resource_index/packages' / package).is_file()
    assert (PREFIX / 'share' / package / 'package.xml').is_file()
    scripts = list(console_scripts(package))
    assert scripts, f'{package} has no executables'
    for name, module, function in scripts:
        executable = PREFIX / 'lib' / package / name
        assert os.access(executable, os.X_OK), f'{executable} missing'
        spec = importlib.util.find_spec(module)
        assert spec is not None, f'{package}/{name}: module {module} not installed'
        assert f'def {function}(' in Path(spec.origin).read_text()


#: ROS packages the code may import: their rosdep key is their name.
ROS_PACKAGES = {'rclpy', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
                'std_srvs', 'builtin_interfaces', 'rcl_interfaces', 'ament_index_python',
                *PACKAGES}
#: Import name -> rosdep key of the third-party modules that have one.
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'serial': 'python3-serial',
               'zstandard': 'python3-zstandard', 'lz4': 'python3-lz4'}
#: Import name -> pip distribution of those without a rosdep key: named in a package.xml
#: comment ``<!-- pip: a, b (...) -->``, pinned in requirements.txt and listed in the README.
PIP_ONLY = {'control': 'control', 'rosbags': 'rosbags', 'mcap': 'mcap',
            'foxglove': 'foxglove-sdk'}
#: Import name -> system package of optional hardware modules, named in a package.xml comment.
OPTIONAL = {'comedi': 'python3-comedilib'}


def imported_modules(package):
    """Return the top-level names of every module the package's code imports (not stdlib)."""
    imported = set()
    for path in (REPO / 'src' / package / package).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module.split('.')[0])
    return imported - set(sys.stdlib_module_names) - {package}


def pip_comment(text):
    """Return the distributions of a package.xml's ``<!-- pip: a, b (...) -->`` comment."""
    found = re.search(r'<!--\s*pip:([^(>]*)', text)
    return {name.strip() for name in found.group(1).split(',')} if found else set()


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_declares_every_module_the_code_imports(package):
    text = (REPO / 'src' / package / 'package.xml').read_text()
    manifest = ElementTree.fromstring(text)
    declared = {element.text for element in manifest.iter() if element.tag.endswith('depend')}
    requirements = (REPO / 'requirements.txt').read_text()
    readme = (REPO / 'README.md').read_text()
    for module in sorted(imported_modules(package)):
        if module in ROS_PACKAGES or module in ROSDEP_KEYS:
            key = ROSDEP_KEYS.get(module, module)
            assert key in declared, f'{package}/package.xml lacks <exec_depend>{key}'
        elif module in PIP_ONLY:
            name = PIP_ONLY[module]
            assert name in pip_comment(text), \
                f'{package}/package.xml: name the pip-only {name} in <!-- pip: ... -->'
            assert re.search(rf'^{re.escape(name)}==', requirements, re.MULTILINE), name
            assert f'`{name}`' in readme, f'README: list the pip-only {name}'
        elif module in OPTIONAL:
            assert OPTIONAL[module] in text, f'{package}/package.xml: name {OPTIONAL[module]}'
        else:
            pytest.fail(f'{package} imports {module}: declare it in package.xml and map it '
                        'here (ROSDEP_KEYS, PIP_ONLY or OPTIONAL)')


def test_the_dependency_check_reads_imports_and_pip_comments():
    assert {'numpy', 'rclpy', 'mcap', 'foxglove'} <= imported_modules('pms_ident')
    assert pip_comment('<!-- pip: rosbags, mcap (no key) -->') == {'rosbags', 'mcap'}
    assert pip_comment('<exec_depend>rclpy</exec_depend>') == set()
