"""The installed workspace: what `ros2 run` and `ros2 launch` need on a real Jazzy install."""

import ast
import importlib.util
import os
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


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_lists_the_ros_packages_the_code_imports(package):
    manifest = ElementTree.parse(REPO / 'src' / package / 'package.xml').getroot()
    declared = {element.text for element in manifest.iter() if element.tag.endswith('depend')}
    ros_packages = {'rclpy', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
                    'std_srvs', 'builtin_interfaces', 'rcl_interfaces', 'ament_index_python',
                    'pms_sim', 'pms_driver', 'pms_controllers', 'pms_ident'} - {package}
    imported = set()
    for path in (REPO / 'src' / package / package).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module.split('.')[0])
    missing = (imported & ros_packages) - declared
    assert not missing, f'{package}/package.xml lacks <exec_depend> for {sorted(missing)}'
