<scene version="3.0.0">
    <!-- A real CT head (InVesalius example, 256x256x108, 0.957x0.957x1.5 mm), from the Debian
         package invesalius-examples (apt-get install invesalius-examples). World units: mm. -->
    <default name="volume" value="/usr/share/doc/invesalius-examples/examples/Cranium.inv3"/>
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
            <lookat origin="250, 560, 250" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><rgb name="radiance" value="0.02, 0.02, 0.02"/></emitter>
    <!-- a key light from the upper front right (used by shading="phong") -->
    <emitter type="directional" id="light">
        <vector name="direction" value="-0.4, -1, -0.6"/>
        <rgb name="irradiance" value="1.3, 1.25, 1.2"/>
    </emitter>
    <medium type="tfmedium" id="medium">
        <string name="filename" value="$volume"/>
        <string name="transfer_function" value="tf/ct_bone_skin.json"/>
    </medium>
    <shape type="cube" id="volume">
        <transform name="to_world"><scale value="130"/></transform>
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
