<scene version="3.0.0">
    <!-- A T1-weighted MRI head (the Colin 27 'ch2' template, 181x217x181 voxels of 1 mm) from the
         Debian package mricron-data (apt-get install mricron-data), where its NIfTI affine puts it
         (RAS, mm: x left to right, y back to front, z up; centred at 0, -17, 19). Keys for mi.traverse: sensor.*, environment.*, medium.* -->
    <default name="volume" value="/usr/share/mricron/templates/ch2.nii.gz"/>
    <default name="transfer_function" value="tf/mri_t1_head.json"/>
    <default name="eye" value="330, 463, 199"/>
    <default name="spp" value="4"/>
    <default name="res" value="512"/>
    <default name="shading" value="emission"/>
    <default name="gradient" value="precomputed"/>
    <integrator type="dvr" id="integrator">
        <string name="shading" value="$shading"/>
        <string name="gradient" value="$gradient"/>
    </integrator>
    <sensor type="perspective" id="sensor">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="$eye" target="0, -17, 19" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><rgb name="radiance" value="0.02, 0.02, 0.025"/></emitter>
    <!-- a key light from the upper front right (used by shading="phong") -->
    <emitter type="directional" id="light">
        <vector name="direction" value="-0.5, -1, -0.6"/>
        <rgb name="irradiance" value="1.3, 1.25, 1.2"/>
    </emitter>
    <medium type="tfmedium" id="medium">
        <string name="filename" value="$volume"/>
        <string name="transfer_function" value="$transfer_function"/>
    </medium>
    <!-- the box that holds the medium: the volume's extent (217 mm along y) and a margin -->
    <shape type="cube" id="volume">
        <transform name="to_world"><scale value="112"/><translate value="0, -17, 19"/></transform>
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
